// Kernels cloned for wider vector units: GCC compiles a function marked TWIN_SIMD_CLONES for
// AVX-512, AVX2 and the baseline and picks one when the program loads (an ifunc). The files
// that use it are compiled with -ffp-contract=off (no fused multiply-adds) and
// -fno-trapping-math (branches may become selects): only IEEE-exact operations remain, so every
// clone, and so every machine, gives the baseline's bits. Internal to sim/.
#pragma once

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define TWIN_SIMD_CLONES __attribute__((target_clones("arch=x86-64-v4", "avx2", "default")))
#else
#define TWIN_SIMD_CLONES
#endif

// Before a loop whose arrays do not overlap (a kernel's inputs and outputs): lets GCC vectorise
// it without run-time alias checks, which it gives up on beyond a few pointers.
#if defined(__GNUC__) && !defined(__clang__)
#define TWIN_IVDEP _Pragma("GCC ivdep")
#else
#define TWIN_IVDEP
#endif

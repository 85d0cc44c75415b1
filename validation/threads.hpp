// The process's thread limit for OpenCV and TBB (`--threads N`; the command line's binder is
// cli::AddThreadsOption). Results do not depend on it (tests/test_determinism.cpp).
#pragma once

namespace twin::validation {

// Sets the limit for the rest of the process (OpenCV, TBB); 0 or less (all cores): leaves it.
void LimitThreads(int threads);

}  // namespace twin::validation

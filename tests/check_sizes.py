#!/usr/bin/env python3
"""The size rules of docs/design.md ("Sizes"): no function over 150 lines, no source file over
800 lines, except what the design's exception table names with its reason; validation/cli/ no
more than 1300 lines.

Functions are found the way clang-format (Google style) lays them out: a definition starts at
column 0 (namespaces are not indented) and its body closes with a `}` at column 0, so a
definition runs from the first line of its signature to that brace; a member defined inside a
class body starts at column 2 and closes with a `}` at column 2. Namespaces, enums and
initialised tables are skipped.

usage: check_sizes.py SOURCE_ROOT [--list]   (--list prints every measured function over 100
lines and every file over 600, largest first)
"""
import pathlib
import re
import sys

MAX_FUNCTION_LINES = 150
MAX_FILE_LINES = 800
MAX_CLI_LINES = 1300
FOLDERS = ("pipeline", "sim", "validation", "tests")
SUFFIXES = (".cpp", ".hpp")

# A column-0 line that opens something other than a function body.
NOT_A_FUNCTION = re.compile(
    r"^(namespace\b|struct\b|class\b|union\b|enum\b|extern\b|template\s*<[^>]*>\s*(struct|class)\b"
    r"|#|//|/\*|\*|using\b|typedef\b)")


CONTROL = re.compile(r"^\s*(if|for|while|switch|return|else|do|case|catch|try)\b")


def functions(path):
  """(name, first line, line count) of each function definition in `path`: column-0 ones, and
  members defined inside a column-0 class or struct body (indented by 2, closed by `  }`)."""
  lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
  out = []
  i = 0
  while i < len(lines):
    line = lines[i]
    if re.match(r"^(template\s*<.*>\s*)?(class|struct)\b[^;]*\{\s*$", line):
      end = i + 1
      while end < len(lines) and not lines[end].startswith("}"):
        end += 1
      out += members(lines, i + 1, end)
      i = end + 1
      continue
    if not line or line[0].isspace() or line[0] in "{}" or NOT_A_FUNCTION.match(line):
      i += 1
      continue
    # Gather the signature up to its opening brace or a terminating semicolon.
    j = i
    signature = line
    while not signature.rstrip().endswith("{") and ";" not in lines[j] and j + 1 < len(lines):
      j += 1
      signature += " " + lines[j].strip()
    if not signature.rstrip().endswith("{") or "(" not in signature or "=" in signature.split("(")[0]:
      i = j + 1
      continue
    k = j + 1
    while k < len(lines) and not lines[k].startswith("}"):
      k += 1
    out.append((name_of(signature), i + 1, k - i + 1))
    i = k + 1
  return out


def name_of(signature):
  return re.sub(r"\s*\(.*", "", signature).split()[-1] if signature.strip() else "?"


def members(lines, begin, end):
  """Member functions defined in a class body lines[begin:end] (members indented by 2)."""
  out = []
  i = begin
  while i < end:
    line = lines[i]
    if (not line.startswith("  ") or line.startswith("   ") or CONTROL.match(line) or
        line.strip().startswith(("//", "#")) or "(" not in line):
      i += 1
      continue
    j = i
    signature = line
    while not signature.rstrip().endswith("{") and ";" not in lines[j] and j + 1 < end:
      j += 1
      signature += " " + lines[j].strip()
    head = signature.split("(")[0]
    if not signature.rstrip().endswith("{") or "=" in head or "[" in head:
      i = j + 1
      continue
    k = j + 1
    while k < end and not lines[k].startswith("  }"):
      k += 1
    out.append((name_of(signature), i + 1, k - i + 1))
    i = k + 1
  return out


def exceptions(root):
  """Paths (file:function or file) named in docs/design.md's size exception table."""
  design = (root / "docs" / "design.md").read_text(encoding="utf-8")
  names = set()
  section = re.search(r"^## Sizes\n(.*?)(?=^## |\Z)", design, re.S | re.M)
  if section:
    for row in re.finditer(r"^\|\s*`([^`]+)`\s*\|", section.group(1), re.M):
      names.add(row.group(1))
  return names


def main():
  root = pathlib.Path(sys.argv[1])
  listing = "--list" in sys.argv
  allowed = exceptions(root)
  problems = []
  measured = []
  cli_lines = 0
  for folder in FOLDERS:
    for path in sorted((root / folder).rglob("*")):
      if path.suffix not in SUFFIXES or "node_modules" in path.parts:
        continue
      rel = path.relative_to(root).as_posix()
      count = len(path.read_text(encoding="utf-8", errors="replace").splitlines())
      if rel.startswith("validation/cli/"):
        cli_lines += count
      if count > MAX_FILE_LINES and rel not in allowed:
        problems.append(f"{rel}: {count} lines (at most {MAX_FILE_LINES})")
      measured.append((count, rel, "file"))
      for name, first, length in functions(path):
        measured.append((length, f"{rel}:{name}", f"line {first}"))
        if length > MAX_FUNCTION_LINES and f"{rel}:{name}" not in allowed:
          problems.append(f"{rel}:{first}: {name} is {length} lines (at most {MAX_FUNCTION_LINES})")
  if cli_lines > MAX_CLI_LINES:
    problems.append(f"validation/cli/: {cli_lines} lines (at most {MAX_CLI_LINES}: the program "
                    "only binds options and calls the folder that owns the work)")
  if listing:
    for length, what, where in sorted(measured, reverse=True):
      if (where == "file" and length > 600) or (where != "file" and length > 100):
        print(f"{length:5d}  {what}  {where}")
    print(f"validation/cli/: {cli_lines} lines")
  for p in problems:
    print(p)
  stale = [name for name in allowed
           if not any(what == name for _, what, _ in measured)]
  for name in stale:
    problems.append(f"docs/design.md names {name} as a size exception, but it does not exist")
    print(problems[-1])
  print(f"check_sizes: {len(problems)} problem(s)")
  return 1 if problems else 0


if __name__ == "__main__":
  sys.exit(main())

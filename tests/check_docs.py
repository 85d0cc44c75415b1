#!/usr/bin/env python3
"""The documentation's rules (docs/design.md), checked on README.md and docs/*.md:

- every relative link and image points at a file that exists, and an #anchor at a heading of its
  target (GitHub's rule: lowercase, punctuation dropped, spaces to hyphens, -N for repeats;
  headings inside code fences are not headings);
- the README has at most 200 lines and no line over 120 characters;
- the docs speak of the software, not of its making: no issue numbers, commit hashes or sessions.

Usage: check_docs.py SOURCE_DIR. Prints each problem on one line and exits 1 when there is any.
"""
import pathlib
import re
import sys
import unicodedata

MAX_README_LINES = 200
MAX_README_WIDTH = 120
HISTORY = re.compile(r"\b(issue \d+|issues? \d+'s|this issue|the issue's|sessions?|sittings?|"
                     r"commit [0-9a-f]{7,40})\b", re.I)
FENCE = re.compile(r"\s*(```|~~~)")


def slug(heading):
  heading = re.sub(r"<[^>]+>", "", heading).strip().lower()
  out = []
  for c in heading:
    cat = unicodedata.category(c)
    if c in " -_" or cat[0] in "LN" or cat == "Mn":
      out.append("-" if c == " " else c)
  return "".join(out)


def anchors(path):
  seen, found, fence = {}, set(), False
  for line in path.read_text(encoding="utf-8").split("\n"):
    if FENCE.match(line):
      fence = not fence
      continue
    m = not fence and re.match(r"(#{1,6})\s+(.*?)\s*#*\s*$", line)
    if m:
      s = slug(m.group(2))
      n = seen.get(s, 0)
      seen[s] = n + 1
      found.add(s if n == 0 else f"{s}-{n}")
  return found


def main():
  root = pathlib.Path(sys.argv[1])
  files = [root / "README.md"] + sorted((root / "docs").glob("*.md"))
  problems = []
  links = 0
  for f in files:
    rel = f.relative_to(root).as_posix()
    lines = f.read_text(encoding="utf-8").split("\n")
    fence = False
    for no, line in enumerate(lines, 1):
      if HISTORY.search(line):
        problems.append(f"{rel}:{no}: speaks of the software's making: "
                        f"'{HISTORY.search(line).group(0)}'")
      if FENCE.match(line):
        fence = not fence
        continue
      if fence:
        continue
      for m in re.finditer(r"!?\[[^\]]*\]\(([^)\s]+)\)", line):
        url = m.group(1)
        if re.match(r"[a-z]+:", url):
          continue
        links += 1
        path, _, frag = url.partition("#")
        target = (f.parent / path).resolve() if path else f
        if not target.exists():
          problems.append(f"{rel}:{no}: links to a missing file: {url}")
        elif frag and target.suffix == ".md" and frag not in anchors(target):
          problems.append(f"{rel}:{no}: links to a missing heading: {url}")
  readme = (root / "README.md").read_text(encoding="utf-8").rstrip("\n").split("\n")
  if len(readme) > MAX_README_LINES:
    problems.append(f"README.md: {len(readme)} lines (at most {MAX_README_LINES})")
  for no, line in enumerate(readme, 1):
    if len(line) > MAX_README_WIDTH:
      problems.append(f"README.md:{no}: {len(line)} characters (at most {MAX_README_WIDTH})")
  for p in problems:
    print(p)
  print(f"check_docs: {links} links in {len(files)} files, {len(problems)} problem(s)")
  return 1 if problems else 0


if __name__ == "__main__":
  sys.exit(main())

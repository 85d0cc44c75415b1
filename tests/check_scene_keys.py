#!/usr/bin/env python3
"""docs/scenes.md against the scene reader: every key the reader accepts is on the page, and the
page lists no key the reader does not know.

The reader (sim/params.hpp) accepts a key exactly when a reader function asks a Params for it by
name, with one of the methods of sim/params.cpp that call Read() (GetDouble, ..., Child, List);
CheckAllKeysUsed refuses the rest. So the accepted keys are the string literals of those calls,
each placed at its full path by following the Params through the code from the scene file's
root: the functions of sim/scene.cpp that build a root Params (ParseScene, ParseSceneHead), the
local variables made from it (`const Params lens = p.Child("lens")`,
`for (const Params& p : root.List("lights"))`), the calls that pass a Params (and a key) on to a
function of sim/*.cpp or a local lambda, and the branches of an object's or a light's type
(`if (type == "plate")`), which give paths such as `objects[type=plate].size_mm`. A read this
cannot place is an error, so a new way of reading keys is noticed rather than missed.

The page's keys: the first column (in backticks) of each table whose header's first cell is
`key`, placed by the headings above it: a heading's code spans extend its parent heading's path
(a heading `rig`, then under it `lens`, gives rig.lens), a span `type: X` narrows a list
(objects[] to objects[type=X]), and a heading without such a span keeps its parent's path.

usage: check_scene_keys.py SOURCE_ROOT [PAGE]   (PAGE: default SOURCE_ROOT/docs/scenes.md)
"""
import bisect
import pathlib
import re
import sys

KEYWORDS = {"if", "for", "while", "switch", "catch", "return", "sizeof", "decltype", "static_cast",
            "alignof", "noexcept", "defined"}
IDENT = r"[A-Za-z_]\w*"


class ReaderError(Exception):
  pass


# ---- C++ text -------------------------------------------------------------------------------


def skip_literal(text, i):
  """The index after the string or character literal starting at text[i]."""
  quote = text[i]
  i += 1
  while i < len(text) and text[i] != quote:
    i += 2 if text[i] == "\\" else 1
  return i + 1


def strip_comments(text):
  """The text with comments blanked (newlines kept, so offsets and lines stay), and the spans
  of its string and character literals."""
  out, spans = [], []
  i = 0
  while i < len(text):
    c = text[i]
    if c in "\"'":
      j = skip_literal(text, i)
      out.append(text[i:j])
      spans.append((i, j))
      i = j
    elif text.startswith("//", i):
      j = text.find("\n", i)
      j = len(text) if j < 0 else j
      out.append(" " * (j - i))
      i = j
    elif text.startswith("/*", i):
      j = text.find("*/", i + 2)
      j = len(text) if j < 0 else j + 2
      out.append(re.sub(r"[^\n]", " ", text[i:j]))
      i = j
    else:
      out.append(c)
      i += 1
  return "".join(out), spans


class Source:
  """One file's text without comments, and where its literals are."""

  def __init__(self, text, file):
    self.text, spans = strip_comments(text)
    self.file = file
    self.starts = [a for a, _ in spans]
    self.ends = [b for _, b in spans]

  def in_literal(self, pos):
    k = bisect.bisect_right(self.starts, pos) - 1
    return k >= 0 and pos < self.ends[k]

  def finditer(self, pattern, lo=0, hi=None, masked=None):
    """Matches of `pattern` in text[lo:hi] (or `masked`, a copy of text) outside literals, with
    offsets into the whole text."""
    text = self.text if masked is None else masked
    rx = re.compile(pattern) if isinstance(pattern, str) else pattern
    for m in rx.finditer(text, lo, len(text) if hi is None else hi):
      if not self.in_literal(m.start()):
        yield m


def matching(text, i):
  """The index of the bracket that closes the one at text[i]."""
  pairs = {"(": ")", "{": "}", "[": "]"}
  stack = [pairs[text[i]]]
  i += 1
  while i < len(text):
    c = text[i]
    if c in "\"'":
      i = skip_literal(text, i)
      continue
    if c in pairs:
      stack.append(pairs[c])
    elif c in ")}]":
      if c != stack.pop():
        raise ReaderError(f"unbalanced brackets at offset {i}")
      if not stack:
        return i
    i += 1
  raise ReaderError("unbalanced brackets")


def split_top(text, angles=False):
  """`text` split at the commas outside brackets (and <>, with `angles`) and literals."""
  opening, closing = ("([{<", ")]}>") if angles else ("([{", ")]}")
  parts, depth, start, i = [], 0, 0, 0
  while i < len(text):
    c = text[i]
    if c in "\"'":
      i = skip_literal(text, i)
      continue
    if c in opening:
      depth += 1
    elif c in closing:
      depth -= 1
    elif c == "," and depth == 0:
      parts.append(text[start:i])
      start = i + 1
    i += 1
  parts.append(text[start:])
  return [p.strip() for p in parts if p.strip()]


def squeeze(expr):
  """`expr` without whitespace outside literals."""
  out, i = [], 0
  while i < len(expr):
    if expr[i] in "\"'":
      j = skip_literal(expr, i)
      out.append(expr[i:j])
      i = j
    else:
      if not expr[i].isspace():
        out.append(expr[i])
      i += 1
  return "".join(out)


class Callable:
  """A function of sim/*.cpp or a lambda in one: its parameters and the span of its body."""

  def __init__(self, name, params, src, body_start, body_end, line):
    self.name, self.src, self.line = name, src, line
    self.body_start, self.body_end = body_start, body_end
    self.params = []  # (kind, name): kind "params" (a Params), "key" (a string) or None
    for p in split_top(params, angles=True):
      p = p.split("=")[0].strip()
      m = re.search(rf"({IDENT})\s*$", p)
      if not m:
        continue
      decl, kind = p[:m.start()], None
      if re.search(r"\bParams\s*&", decl):
        kind = "params"
      elif re.search(r"std::string\s*&|char\s*\*", decl):
        kind = "key"
      self.params.append((kind, m.group(1)))
    self.lambdas = {}  # name -> Callable: a function's local lambdas

  def takes_params(self):
    return any(kind == "params" for kind, _ in self.params)


def find_definitions(src):
  """The function definitions of a Source, each with its local lambdas."""
  text, out = src.text, []
  for m in src.finditer(rf"(?<![\w.>:])({IDENT})\s*\("):
    if m.group(1) in KEYWORDS:
      continue
    close = matching(text, m.end() - 1)
    after = re.compile(r"\s*(const\s*)?(noexcept\s*)?(->\s*[^{;=()]+)?\{").match(text, close + 1)
    if not after:
      continue
    brace = after.end() - 1
    end = matching(text, brace)
    fn = Callable(m.group(1), text[m.end():close], src, brace + 1, end,
                  text.count("\n", 0, m.start()) + 1)
    for lm in src.finditer(rf"\bauto\s+({IDENT})\s*=\s*\[[^\]]*\]\s*\(", brace + 1, end):
      lclose = matching(text, lm.end() - 1)
      lafter = re.compile(r"\s*(mutable\s*)?(->\s*[^{;=()]+)?\{").match(text, lclose + 1)
      if not lafter:
        continue
      lbrace = lafter.end() - 1
      fn.lambdas[lm.group(1)] = Callable(lm.group(1), text[lm.end():lclose], src, lbrace + 1,
                                         matching(text, lbrace),
                                         text.count("\n", 0, lm.start()) + 1)
    out.append(fn)
  return out


# ---- following the Params ---------------------------------------------------------------------


def read_methods(root):
  """The Params methods that mark a key read (sim/params.cpp): those that call Read(), or call
  one that does (GetDouble calls GetOptionalDouble)."""
  src = Source((root / "sim" / "params.cpp").read_text(encoding="utf-8"), "sim/params.cpp")
  bodies = {}
  for m in src.finditer(rf"\bParams::({IDENT})\s*\("):
    brace = src.text.find("{", matching(src.text, m.end() - 1))
    bodies[m.group(1)] = src.text[brace:matching(src.text, brace)]
  reads = {"Read"}
  while True:
    more = {name for name, body in bodies.items()
            if name not in reads and any(re.search(rf"\b{r}\s*\(", body) for r in reads)}
    if not more:
      break
    reads |= more
  reads.discard("Read")
  if not {"GetDouble", "Child", "List"} <= reads:
    raise ReaderError("sim/params.cpp: cannot find which Params methods read a key")
  return sorted(reads)


def read_call(methods):
  """A call of a read method: receiver (a variable, maybe indexed, maybe followed by Child("...")
  calls), method, first argument (a key literal or a variable)."""
  receiver = rf'(?<![\w.>:]){IDENT}(?:\[\w+\])?(?:\.Child\("\w*"\))*'
  return re.compile(rf'({receiver})\.({"|".join(methods)})\(\s*("(\w*)"|{IDENT})?')



def join(path, key):
  return f"{path}.{key}" if path else key


class Reader:
  """The keys the scene reader accepts: path -> "file:line" of a read."""

  def __init__(self, root):
    self.read_call = read_call(read_methods(root))
    self.functions = {}  # name -> [Callable]: the functions with a Params parameter
    self.entries = []
    self.keys = {}
    self.done = set()
    for path in sorted((root / "sim").glob("*.cpp")):
      if path.name == "params.cpp":  # the Params class itself
        continue
      src = Source(path.read_text(encoding="utf-8"), path.relative_to(root).as_posix())
      for fn in find_definitions(src):
        if fn.takes_params():
          self.functions.setdefault(fn.name, []).append(fn)
        if src.file == "sim/scene.cpp" and any(src.finditer(
            rf"\bParams\s+{IDENT}\s*\(", fn.body_start, fn.body_end)):
          self.entries.append(fn)
    if not self.entries:
      raise ReaderError("no function of sim/scene.cpp builds a root Params")

  def run(self):
    for fn in self.entries:
      self.follow(fn, {}, None)
    return self.keys

  @staticmethod
  def where(fn, offset):
    return f"{fn.src.file}:{fn.src.text.count(chr(10), 0, offset) + 1}"

  def follow(self, fn, env, outer):
    """Follows fn's body with env: variable -> ("params", [paths]) (a Params), ("list", [paths])
    (a list of them) or ("key", [literals] or None) (a key). `outer`: a lambda's function."""
    memo = (fn.src.file, fn.line, fn.name, repr(sorted(env.items())))
    if memo in self.done:
      return
    self.done.add(memo)
    src, lo, hi = fn.src, fn.body_start, fn.body_end
    text = src.text
    masked = text  # a lambda's body is followed where it is called
    for lam in fn.lambdas.values():
      masked = (masked[:lam.body_start] + " " * (lam.body_end - lam.body_start) +
                masked[lam.body_end:])
    env = dict(env)
    regions = self.type_regions(fn, masked)
    lambdas = dict(outer.lambdas if outer else {}, **fn.lambdas)

    def evaluate(expr, at):
      """The value of a Params expression at offset `at`, or None."""
      expr = squeeze(expr)
      m = re.fullmatch(rf'({IDENT})(\[\w+\])?((?:\.Child\("\w*"\))*)(\.List\("(\w*)"\))?', expr)
      if not m or m.group(1) not in env or env[m.group(1)][0] not in ("params", "list"):
        return None
      kind, paths = env[m.group(1)]
      if (kind == "list") != bool(m.group(2)):
        return None
      out = []
      for path in paths:
        for start, end, var, type_name in regions:
          if var == m.group(1) and start <= at < end and path.endswith("[]"):
            path = f"{path[:-2]}[type={type_name}]"
        for child in re.findall(r'\.Child\("(\w*)"\)', m.group(3)):
          path = join(path, child)
          self.keys.setdefault(path, self.where(fn, at))
        out.append(path)
      if not m.group(4):
        return ("params", out)
      out = [join(p, m.group(5)) for p in out]
      for p in out:
        self.keys.setdefault(p, self.where(fn, at))
      return ("list", [p + "[]" for p in out])

    # The variables that hold a Params or a list of them, in the order they are declared.
    decls = []
    for m in src.finditer(
        rf"\b(?:const\s+)?(?:Params|auto|std::vector<Params>)\s+({IDENT})\s*=", lo, hi, masked):
      decls.append((m.start(), m.group(1), masked[m.end():masked.find(";", m.end())], False))
    for m in src.finditer(rf"\bfor\s*\(\s*(?:const\s+)?(?:Params|auto)\s*&?\s*({IDENT})\s*:",
                          lo, hi, masked):
      close = matching(masked, masked.index("(", m.start()))
      decls.append((m.start(), m.group(1), masked[m.end():close], True))
    for m in src.finditer(rf"\bParams\s+({IDENT})\s*\(", lo, hi, masked):
      decls.append((m.start(), m.group(1), None, False))
    for at, name, expr, element in sorted(decls):
      if expr is None:
        env[name] = ("params", [""])  # the document's root
        continue
      value = evaluate(expr, at)
      if value and element:
        value = ("params", value[1]) if value[0] == "list" else None
      if value:
        env[name] = value
    # Reads.
    for m in src.finditer(self.read_call, lo, hi, masked):
      recv = evaluate(m.group(1), m.start())
      if recv is None or recv[0] != "params":
        raise ReaderError(f"{self.where(fn, m.start())}: cannot tell which Params "
                          f"'{m.group(1)}' is")
      if m.group(4) is not None:
        keys = [m.group(4)]
      else:
        arg = m.group(3)
        if arg not in env or env[arg][0] != "key" or env[arg][1] is None:
          raise ReaderError(f"{self.where(fn, m.start())}: cannot tell which key '{arg}' is")
        keys = env[arg][1]
      for path in recv[1]:
        for key in keys:
          self.keys.setdefault(join(path, key), self.where(fn, m.start()))
    # Calls that hand a Params (and maybe a key) on.
    for m in src.finditer(rf"(?<![\w.>:])({IDENT})\s*\(", lo, hi, masked):
      name = m.group(1)
      targets = [lambdas[name]] if name in lambdas else self.functions.get(name, [])
      if not targets:
        continue
      args = split_top(masked[m.end():matching(masked, m.end() - 1)])
      fitting = [t for t in targets if len(t.params) == len(args)]
      fitting = [t for t in fitting if t.src is src] or fitting
      if not fitting:
        raise ReaderError(f"{self.where(fn, m.start())}: no {name}() of {len(args)} arguments")
      for target in fitting:
        callee = dict(env) if name in lambdas else {}  # a lambda sees its function's variables
        for (kind, pname), arg in zip(target.params, args):
          if kind == "params":
            value = evaluate(arg, m.start())
            if not value or value[0] != "params":
              raise ReaderError(f"{self.where(fn, m.start())}: cannot tell which Params "
                                f"{name}() is given ('{arg}')")
            callee[pname] = value
          elif kind == "key":
            literal = re.fullmatch(r'"(\w*)"', squeeze(arg))
            if literal:
              callee[pname] = ("key", [literal.group(1)])
            elif arg in env and env[arg][0] == "key":
              callee[pname] = env[arg]
            else:
              callee[pname] = ("key", None)
        self.follow(target, callee, (outer or fn) if name in lambdas else None)

  @staticmethod
  def type_regions(fn, masked):
    """(start, end, Params variable, type) of each `if (t == "X")` branch of fn where t holds
    that variable's key `type`."""
    src, out = fn.src, []
    for m in src.finditer(rf'\b({IDENT})\s*=\s*({IDENT})\.(?:RequireString|GetString)\(\s*"type"',
                          fn.body_start, fn.body_end, masked):
      for b in src.finditer(rf'\bif\s*\(\s*{m.group(1)}\s*==\s*"(\w+)"\s*\)\s*',
                            fn.body_start, fn.body_end, masked):
        if masked[b.end()] == "{":
          end = matching(masked, b.end())
        else:
          end = masked.find(";", b.end())
        out.append((b.end(), end, m.group(2), b.group(1)))
    return out


# ---- the page ---------------------------------------------------------------------------------

PATH_SPAN = re.compile(r"^[a-z_][a-z0-9_]*(\[\])?(\.[a-z_][a-z0-9_]*(\[\])?)*$")
TYPE_SPAN = re.compile(r"^type: ([a-z_]+)$")
KEY = re.compile(r"^[a-z_][a-z0-9_]*$")


def page_keys(page):
  """path -> line of each key the page's key tables list, and the problems found."""
  keys, problems = {}, []
  headings = [(0, [""])]  # (level, paths)
  lines = page.read_text(encoding="utf-8").splitlines()
  fenced = False
  in_table = is_key_table = False
  for n, line in enumerate(lines, 1):
    if line.startswith("```"):
      fenced = not fenced
      continue
    if fenced:
      continue
    h = re.match(r"^(#{1,6})\s+(.*)$", line)
    if h:
      level = len(h.group(1))
      while headings[-1][0] >= level:
        headings.pop()
      parent = headings[-1][1]
      paths = []
      for span in re.findall(r"`([^`]+)`", h.group(2)):
        t = TYPE_SPAN.match(span)
        if t:
          for p in parent:
            if not p.endswith("[]"):
              problems.append(f"{page.name}:{n}: `{span}` under a heading that is no list")
            else:
              paths.append(f"{p[:-2]}[type={t.group(1)}]")
        elif PATH_SPAN.match(span):
          paths += [join(p, span) for p in parent]
      headings.append((level, paths or parent))
      in_table = False
      continue
    if not line.startswith("|"):
      in_table = False
      continue
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    if not in_table:
      in_table = True
      is_key_table = cells[0].lower() == "key"
      continue
    if not is_key_table or re.fullmatch(r"[-: ]*", cells[0]):
      continue
    spans = re.findall(r"`([^`]+)`", cells[0])
    if not spans:
      problems.append(f"{page.name}:{n}: a key table's row names no key in backticks")
    for span in spans:
      if not KEY.match(span):
        problems.append(f"{page.name}:{n}: `{span}` is not a key name")
        continue
      for p in headings[-1][1]:
        path = join(p, span)
        if path in keys:
          problems.append(f"{page.name}:{n}: {path} is listed twice (line {keys[path]})")
        keys[path] = n
  return keys, problems


def main():
  if len(sys.argv) not in (2, 3):
    print(__doc__)
    return 2
  root = pathlib.Path(sys.argv[1])
  page = pathlib.Path(sys.argv[2]) if len(sys.argv) == 3 else root / "docs" / "scenes.md"
  try:
    accepted = Reader(root).run()
  except ReaderError as e:
    print(f"check_scene_keys: cannot follow the scene reader: {e}")
    return 1
  documented, problems = page_keys(page)
  for path in sorted(set(accepted) - set(documented)):
    problems.append(f"{path}: the reader accepts it ({accepted[path]}) but {page} does not list it")
  for path in sorted(set(documented) - set(accepted)):
    problems.append(f"{path}: {page}:{documented[path]} lists it but the reader does not accept it")
  for p in problems:
    print(p)
  print(f"check_scene_keys: {len(accepted)} keys accepted, {len(documented)} documented, "
        f"{len(problems)} problem(s)")
  return 1 if problems else 0


if __name__ == "__main__":
  sys.exit(main())

#!/usr/bin/env python3
"""The longest functions and files of a Rust tree: `python3 .ci/longest.py DIR [N]` prints the top N (5)
of each, counting a function from its `fn` line to its closing brace. The coordinator keeps none over 80 lines
and no file over 600 (ARCHITECTURE.md, "Layers")."""
import re, sys, pathlib
root = pathlib.Path(sys.argv[1]); n = int(sys.argv[2]) if len(sys.argv) > 2 else 5
fns, files = [], []
fn_re = re.compile(r'^\s*(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?fn\s+(\w+)')
for p in sorted(root.rglob('*.rs')):
    lines = p.read_text().splitlines()
    files.append((len(lines), str(p)))
    i = 0
    while i < len(lines):
        m = fn_re.match(lines[i])
        if m:
            depth, started, j = 0, False, i
            while j < len(lines):
                code = re.sub(r'"(\\.|[^"\\])*"|\'(\\.|[^\'\\])\'|//.*', '', lines[j])
                depth += code.count('{') - code.count('}')
                if '{' in code: started = True
                if started and depth <= 0: break
                if not started and code.rstrip().endswith(';'): break
                j += 1
            fns.append((j - i + 1, f"{p}:{i+1} {m.group(6)}"))
        i += 1
print("longest functions:"); [print(f"  {l:5d} {w}") for l, w in sorted(fns, reverse=True)[:n]]
print("longest files:"); [print(f"  {l:5d} {w}") for l, w in sorted(files, reverse=True)[:n]]

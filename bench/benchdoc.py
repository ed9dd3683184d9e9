"""The figures of ``make bench`` in doc/benchmarks.md (and the map-quality rows in the README).

Each bench script owns the blocks between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``
that it writes and rewrites them on every run; a missing file or block is created (the
block at the end of the file, under a heading).  Everything outside the blocks is left as
it is.  The scripts still print their ``name: value`` lines.

    with benchdoc.recorded('store', 'bench_store.py', title='Storage'):
        main()            # every `name: value` line it prints goes into the block
"""
import contextlib
import os
import re
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOC = os.path.join(ROOT, 'doc', 'benchmarks.md')
FIGURE = re.compile(r'^([A-Za-z0-9_.<>-]+): (.*)$')
HEADER = """# Benchmarks

The figures of `make bench` (`bench/bench_*.py`). Each block between
`<!-- bench:NAME -->` markers is rewritten by the script named under it on every run.
"""


def markers(name):
    return '<!-- bench:%s -->' % name, '<!-- /bench:%s -->' % name


def footer(script):
    """Which script wrote a block, when and on how many cores (the figures depend on the load)."""
    return '(written by `make bench`, `bench/%s`, %s, %d CPU cores)' % (
        script, time.strftime('%Y-%m-%d'), os.cpu_count() or 0)


def write_block(name, lines, title=None, path=DOC):
    """Replace the block ``name`` of ``path`` by ``lines``; create the file or the block
    (under ``## title``) when missing."""
    begin, end = markers(name)
    block = '\n'.join([begin] + list(lines) + [end])
    text = open(path).read() if os.path.exists(path) else HEADER
    start = text.find(begin)
    stop = text.find(end, start + len(begin)) if start >= 0 else -1
    if start >= 0 and stop >= 0:
        text = text[:start] + block + text[stop + len(end):]
    else:
        text = text.rstrip('\n') + '\n\n' + ('## %s\n\n' % title if title else '') + block + '\n'
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + '.tmp'
    with open(tmp, 'w') as f:
        f.write(text)
    os.replace(tmp, path)
    print('bench_doc_%s: %s' % (name, os.path.relpath(path, ROOT)))
    sys.stdout.flush()


def figures(lines):
    """``name -> value`` (text) of the ``name: value`` lines."""
    out = {}
    for line in lines:
        m = FIGURE.match(line.strip())
        if m:
            out[m.group(1)] = m.group(2)
    return out


def code_block(lines, script):
    """The default block: the figures as printed, then who wrote them."""
    return ['```'] + [line for line in lines if FIGURE.match(line)] + ['```', '', footer(script)]


class _Tee:
    """stdout that also keeps what was printed."""

    def __init__(self, stream):
        self.stream, self.text = stream, []

    def write(self, s):
        self.text.append(s)
        return self.stream.write(s)

    def flush(self):
        self.stream.flush()

    def __getattr__(self, name):
        return getattr(self.stream, name)

    def lines(self):
        return ''.join(self.text).splitlines()


@contextlib.contextmanager
def recorded(name, script, title=None, layout=None):
    """Run the body, then write the ``name: value`` lines it printed into block ``name``;
    ``layout(figures, lines)`` gives the block's lines instead of the default code block.
    Nothing is written when the body raises (or exits)."""
    tee = _Tee(sys.stdout)
    sys.stdout = tee
    try:
        yield
    finally:
        sys.stdout = tee.stream
    lines = [line for line in tee.lines() if FIGURE.match(line) and not line.startswith('bench_doc_')]
    if lines:
        body = layout(figures(lines), lines) if layout else code_block(lines, script)
        write_block(name, body, title=title)

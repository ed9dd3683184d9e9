"""The README stays a front page, and the documentation's links between pages lead somewhere."""
import glob
import os
import re

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LINK = re.compile(r'\]\(([^)\s]+)\)')
pytestmark = pytest.mark.unit


def pages():
    return [os.path.join(REPO, 'README.md')] + sorted(glob.glob(os.path.join(REPO, 'doc', '*.md')))


def anchors(path):
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces to dashes."""
    out = set()
    with open(path) as f:
        for line in f:
            m = re.match(r'#+\s+(.*)', line)
            if m:
                out.add(re.sub(r'[^\w\- ]', '', m.group(1).strip().lower()).replace(' ', '-'))
    return out


def test_the_readme_is_a_front_page_of_at_most_250_lines():
    with open(os.path.join(REPO, 'README.md')) as f:
        assert len(f.read().splitlines()) <= 250


def test_every_relative_link_of_the_readme_and_doc_pages_leads_to_a_file_and_heading():
    broken = []
    for page in pages():
        with open(page) as f:
            text = f.read()
        for target in LINK.findall(text):
            if re.match(r'[a-z]+:', target):
                continue                       # http:, https:, mailto:
            path, _, anchor = target.partition('#')
            full = os.path.normpath(os.path.join(os.path.dirname(page), path)) if path else page
            if not os.path.exists(full):
                broken.append('%s: %s (no such file)' % (os.path.relpath(page, REPO), target))
            elif anchor and full.endswith('.md') and anchor not in anchors(full):
                broken.append('%s: %s (no such heading)' % (os.path.relpath(page, REPO), target))
    assert not broken, broken

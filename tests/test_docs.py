"""The documentation states results, not a diary, and the README stays a short manual.

Every tracked text file is searched for words that date work or say who did it: clock times, "today",
"of mine", "previous run", issue numbers. A measurement's conditions (machine, load) belong in
docs/benchmarks.md and docs/results.md; when or by whom it was made does not belong anywhere.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README_MAX_LINES = 220
PROSE = {".md", ".txt", ".rst"}

# (name, pattern, where): "all" files, or "prose" (Markdown and text) only.
DIARY = [
    ("'of mine'", re.compile(r"\bof mine\b", re.I), "all"),
    ("a previous/earlier/last run", re.compile(r"\b(previous|earlier|last)\s+runs?\b", re.I), "all"),
    ("a work session", re.compile(r"\b(this|that|previous|earlier|last|next|later|another)\s+sessions?\b", re.I),
     "all"),
    # In code, "session" is also pytest's fixture scope, a process session, a Ray or an explorer
    # session: only the prose is held to never using the word.
    ("'session'", re.compile(r"\bsessions?\b", re.I), "prose"),
    ("an issue number", re.compile(r"\bissues?\s*#?\d+", re.I), "all"),
    # "#27", "(#5)"; not a colour (#333, #444444: three or six digits) or an anchor (x.md#2-rules)
    ("an issue reference", re.compile(r"(?<![\w/&#])#(?!\d{3}\b|\d{6}\b)\d+\b(?![\w-])"), "all"),
    # 14:50, 9:05 pm; not a slice (x[8:16], x[:, 9:12]), an ISO timestamp (T10:32:00+00:00) or an
    # argument (polyp=6:15)
    ("a clock time", re.compile(r"(?<![\w:=\[./+-])(?:[01]?\d|2[0-3]):[0-5]\d(?![\d:\]])"), "all"),
    ("a day", re.compile(r"(?<![.\w])(today|yesterday|tonight|tomorrow)\b(?!\s*\()|\b(this|last)\s+(morning|"
                         r"afternoon|evening|night|week)\b", re.I), "all"),
]


def tracked_text_files() -> list[tuple[str, str]]:
    names = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, check=True, capture_output=True).stdout
    files = []
    for name in names.decode().split("\0"):
        path = REPO / name
        if not name or not path.is_file() or path == Path(__file__).resolve():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue  # binary
        try:
            files.append((name, data.decode("utf-8")))
        except UnicodeDecodeError:
            continue
    return files


def diary_lines(name: str, text: str) -> list[str]:
    prose = Path(name).suffix.lower() in PROSE
    found = []
    for number, line in enumerate(text.splitlines(), 1):
        for what, pattern, where in DIARY:
            if where == "prose" and not prose:
                continue
            match = pattern.search(line)
            if match:
                found.append(f"{name}:{number}: {what} ({match.group(0)!r}): {line.strip()[:120]}")
    return found


def test_the_patterns_catch_diary_lines_and_spare_code():
    caught = ["(14:50-16:18, the machine shared with jobs of mine)", "an earlier run on seed 11",
              "the previous session's run", "issue 12 item 2 open", "fixed in #27", "With today's labels",
              "measured this morning"]
    spared = ["values[:, 6:9], values[:, 9:12], frame[8:16]", 'fill: #333; color="#444444"',
              '"when": "2026-01-05T10:32:00+00:00"', '--pick "polyp=6:15"',
              "colour #1f77b4, anchor docs/x.md#2-rules", "datetime.date.today()", "run the previous submap"]
    for line in caught:
        assert diary_lines("x.md", line), line
    for line in spared:
        assert not diary_lines("x.py", line), line
    assert diary_lines("x.md", "an interrupted session") and not diary_lines("x.py", 'scope="session"')


def test_no_tracked_file_reads_like_a_diary():
    files = tracked_text_files()
    assert any(name == "README.md" for name, _ in files)
    found = [line for name, text in files for line in diary_lines(name, text)]
    assert not found, "diary wording (state results and their conditions instead):\n" + "\n".join(found)


def test_readme_is_short():
    lines = (REPO / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES}): " \
                                            "move measurements to docs/results.md or docs/benchmarks.md"


LINK = re.compile(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def anchors(markdown: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    headings = re.findall(r"^#+\s+(.+?)\s*$", re.sub(r"^```.*?^```", "", markdown, flags=re.M | re.S), re.M)
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("doc", ["README.md", "docs/results.md", "docs/benchmarks.md"])
def test_relative_links_point_to_files(doc):
    source = REPO / doc
    broken = []
    for target in LINK.findall(source.read_text(encoding="utf-8")):
        if re.match(r"[a-z][a-z0-9+.-]*:", target, re.I):
            continue  # a URL
        path, _, anchor = target.partition("#")
        linked = source.parent / path if path else source
        if not linked.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and linked.suffix == ".md" and anchor not in anchors(linked.read_text(encoding="utf-8")):
            broken.append(f"{target} (no such heading)")
    assert not broken, f"{doc} links to what is not there: {broken}"

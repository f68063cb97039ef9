"""The repository's text speaks to users: no work-ticket numbers, work sessions or dated events anywhere, and a
README short enough to read (what, install, two commands, a quick start, links to docs/)."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# where a user could meet them: code, comments, docs, configuration, benchmark tables and reports
TEXT_SUFFIXES = {".py", ".md", ".yml", ".yaml", ".toml", ".sh", ".txt", ".cfg", ".ini"}
MONTH = (
    r"\b(?:jan(?:uary)?|feb(?:ruary)?|mar(?:ch)?|apr(?:il)?|june?|july?|aug(?:ust)?|sep(?:t(?:ember)?)?"
    r"|oct(?:ober)?|nov(?:ember)?|dec(?:ember)?)\b"
)
FORBIDDEN = re.compile(
    r"\bissue[ -]?#?\d+"  # a work item's number; links to other projects' trackers are URLs, which do not match
    r"|\btickets?\b"
    r"|\bsessions?\b"  # the periods the work was done in
    rf"|\b\d{{1,2}} {MONTH}"  # dated events ("16 Dec")
    rf"|{MONTH} \d{{1,2}}\b",
    re.IGNORECASE,
)


def tracked_text_files():
    listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    for name in listed.splitlines():
        path = ROOT / name
        text = path.suffix in TEXT_SUFFIXES or path.name in ("Makefile", "run")
        if text and path.is_file() and path != Path(__file__).resolve():
            yield path


def test_no_ticket_numbers_sessions_or_dated_events_in_the_repository():
    found = []
    for path in tracked_text_files():
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if FORBIDDEN.search(line):
                found.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()[:100]}")
    assert not found, "\n".join(found[:20])


def test_the_pattern_catches_what_it_is_for():
    for text in ("as issue 10 asked", "the issue-8 target", "16 Dec third session", "on December 16", "ticket"):
        assert FORBIDDEN.search(text), text
    for text in ("an issue with the env", "https://github.com/DLR-RM/stable-baselines3/issues/633", "decision 16"):
        assert not FORBIDDEN.search(text), text


def test_the_readme_is_short_and_links_only_to_files_that_exist():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    for target in re.findall(r"\]\(([^)#]+)\)", readme):
        if not target.startswith("http"):
            assert (ROOT / target).is_file(), f"README links to a missing file: {target}"

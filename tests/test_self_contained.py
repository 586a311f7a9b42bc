"""The repository stands alone: no tracked text file points at a file a clone does not have (the team's
folder beside the checkout, a DESIGN.md that is not in the repository) or at a folder of one machine."""
import re
import struct
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
THIS = Path(__file__).resolve().relative_to(ROOT).as_posix()   # it spells the patterns out

# A path out of the repository into a sibling folder; a team file by its name; the home and work folders
# of Linux and macOS machines (a slash or the start before them, so URLs such as example.org/home/ pass);
# a Windows user folder.
OUTSIDE = re.compile(r"\.\./+shared\b")
DESIGN = re.compile(r"\bDESIGN\.md\b")
MACHINE = re.compile(r"(?<![\w.~-])/(?:work|home|Users|root)/|\b[A-Za-z]:\\\\?Users\\")


def tracked_files() -> list[str]:
    """What `git ls-files` lists, read from git's index file (no process: this is a unit test). The
    index format (versions 2 to 4) is git's documented `gitformat-index`."""
    git = ROOT / ".git"
    if git.is_file():   # a worktree or submodule: "gitdir: <path>"
        git = (ROOT / git.read_text().split(":", 1)[1].strip()).resolve()
    if not (git / "index").is_file():
        pytest.skip("not a git checkout: the tracked files are unknown")
    data = (git / "index").read_bytes()
    signature, version, count = struct.unpack_from(">4sII", data)
    assert signature == b"DIRC" and version in (2, 3, 4), (signature, version)
    names, at, previous = [], 12, b""
    for _ in range(count):
        flags = struct.unpack_from(">H", data, at + 60)[0]
        start = at + 62 + (2 if version >= 3 and flags & 0x4000 else 0)
        if version == 4:   # the path is the previous one less N bytes, plus a NUL-ended suffix
            strip, start = _offset_varint(data, start)
            end = data.index(b"\0", start)
            name = previous[:len(previous) - strip] + data[start:end]
            at = end + 1
        else:              # NUL-ended, padded with NULs to a multiple of 8 bytes from the entry's start
            end = data.index(b"\0", start)
            name = data[start:end]
            at += (end - at + 8) // 8 * 8
        previous = name
        names.append(name.decode())
    return sorted(set(names))


def _offset_varint(data: bytes, at: int) -> tuple[int, int]:
    """git's offset encoding (the "varint" of index version 4): (value, position after it)."""
    byte = data[at]
    value = byte & 0x7F
    while byte & 0x80:
        at += 1
        byte = data[at]
        value = ((value + 1) << 7) | (byte & 0x7F)
    return value, at + 1


def text_of(path: Path) -> str | None:
    """The file's text, or None for a binary file (a NUL byte, as git tells them) or a missing one."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:   # deleted in the work tree, not yet in the index
        return None
    return None if b"\0" in data[:8192] else data.decode("utf-8", errors="replace")


def test_no_tracked_file_points_outside_the_repository():
    names = tracked_files()
    design_files = {name for name in names if Path(name).name == "DESIGN.md"}
    hits = []
    for name in names:
        if name == THIS:
            continue
        text = text_of(ROOT / name)
        if text is None:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line) or MACHINE.search(line) or (DESIGN.search(line) and not design_files):
                hits.append(f"{name}:{number}: {line.strip()[:120]}")
    assert not hits, "references to files outside the repository:\n" + "\n".join(hits)


TEAM = ".." + "/" + "shared"   # spelt in pieces, so this file does not cite the folder it looks for


@pytest.mark.parametrize("line, found", [
    (f"see {TEAM}/DESIGN.md", True), (f"see ..//{TEAM[3:]}/notes", True),
    ("DESIGN.md section 4", True),
    ("file = /work/main/x.toml", True), ("(/home/user/x)", True), ("/Users/me/x", True),
    ("C:\\Users\\me\\x", True), ("https://example.org/home/page", False), ("~/work/x", False),
    ("taipan_sitl/shared.py", False), ("docs/design.md", False), ("a/work/b", False),
])
def test_the_patterns_catch_what_they_are_for(line, found):
    assert bool(OUTSIDE.search(line) or MACHINE.search(line) or DESIGN.search(line)) is found

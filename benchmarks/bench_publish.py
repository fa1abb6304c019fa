"""One publication into an output directory that also holds a big tree of the user's
(issue 20, item 9: a ``--out`` like ``/usr`` cost 4.6 s per publish, and a study
publishes every part this way).

The tree is synthetic, a little bigger than this machine's ``/usr`` to six levels
(7,364 directories, 82,372 entries): 10,345 directories of 10 files each, 113,740
entries. The figure is the wall time of publishing 40 small files (the size of
``generate``'s tree; each is fsync-ed) into the directory holding it; the baseline,
measured in the same run on the same tree, is the walk omr_codegen 0.x made before
every publication (six levels below --out, every entry stat-ed), which publishing no
longer does (0.x also listed every directory it found for temporaries: its whole
publish took 4.4 s here, against 0.5 s now).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from omr_codegen.fsutil import publish

#: Directories of the synthetic tree: 20 at the top, each holding the next level.
SHAPE = (20, 6, 5, 4, 3)  # 20 + 120 + 600 + 2400 + 7200 directories, and the top ones

FILES_PER_DIRECTORY = 10
REPEATS = 5


def make_tree(root: Path) -> int:
    """A tree of directories shaped by :data:`SHAPE`, each with a few files; returns the
    number of entries."""
    level, count = [root], 0
    for width in SHAPE:
        nxt = []
        for parent in level:
            for i in range(width):
                d = parent / f"d{i}"
                d.mkdir()
                for k in range(FILES_PER_DIRECTORY):
                    (d / f"f{k}").write_bytes(b"")
                count += 1 + FILES_PER_DIRECTORY
                nxt.append(d)
        level = nxt
    return count


def old_walk(root: Path, depth: int = 6) -> int:
    """omr_codegen 0.x's ``_subdirectories``: every real, not hidden directory six
    levels below ``root``, each entry stat-ed; returns how many it found."""
    found, level = 0, [root]
    for _ in range(depth):
        nxt = []
        for directory in level:
            try:
                entries = list(directory.iterdir())
            except OSError:
                continue
            nxt += [e for e in entries if not e.name.startswith(".") and e.is_dir() and not e.is_symlink()]
        found += len(nxt)
        level = nxt
    return found


def main() -> int:
    files = {f"controller/file{i}.c": f"/* {i} */\n" for i in range(30)}
    files.update({f"fmu/omr_plant/sources/file{i}.c": f"/* {i} */\n" for i in range(10)})
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        (out / "usr").mkdir(parents=True)
        entries = make_tree(out / "usr")
        publish(files, out, stage="generate")
        times, walks = [], []
        for n in range(REPEATS):
            changed = {**files, "controller/file0.c": f"/* run {n} */\n"}
            start = time.perf_counter()
            publish(changed, out, stage="generate")
            times.append(time.perf_counter() - start)
            start = time.perf_counter()
            directories = old_walk(out)
            walks.append(time.perf_counter() - start)
    now, before = statistics.median(times), statistics.median(walks)
    print(f"publish of {len(files)} files beside a tree of {entries:,} entries ({directories:,} directories): "
          f"{now * 1e3:.1f} ms (median of {REPEATS})")
    print(f"baseline: the 0.x walk alone over the same tree, which every publish made first: {before * 1e3:.1f} ms "
          f"(median of {REPEATS})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

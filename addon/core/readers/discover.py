"""Find takes in files and folders (recursive), for batch tools."""
from __future__ import annotations

from pathlib import Path

#: Extensions of takes that carry a full-body reference.
FULL_BODY = (".bvh", ".amc", ".mvnx")
#: Every take a user may convert.
TAKES = FULL_BODY + (".csv",)


def collect_files(paths: list[Path], full_body_only: bool = False,
                  duplicates: list[tuple[Path, Path]] | None = None) -> list[Path]:
    """Every take file under ``paths`` (files as given, folders recursively), sorted, without duplicates.

    A file reached twice (named twice, or through a link) is taken once, under its own name rather than a
    link's (else the first in sorted order); ``duplicates`` (when given) receives ``(skipped name, name
    kept)`` for each, so a caller can say so.

    In folders, hidden files and folders (a name starting with ``.``) are skipped: the temporary files
    of a run that was killed (``.walk.k2j3h4.tmp.bvh``, :func:`..writers.atomic.temp_name`), macOS
    ``._walk.bvh`` companions, ``.git``. A file named explicitly is always taken.
    """
    exts = FULL_BODY if full_body_only else TAKES
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found += [f for f in p.rglob("*") if f.suffix.lower() in exts and not _hidden(f.relative_to(p))
                      and f.is_file() and (f.suffix.lower() != ".csv" or is_recording_csv(f))]
        elif p.exists():
            found.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such file or folder")
    seen: dict[Path, int] = {}  # resolved file → its place in ``out``
    out: list[Path] = []
    for f in sorted(found):
        r = f.resolve()
        if r not in seen:
            seen[r] = len(out)
            out.append(f)
            continue
        kept = out[seen[r]]
        if f == kept:
            continue
        if kept.is_symlink() and not f.is_symlink():  # the file itself keeps its name, not a link to it
            out[seen[r]], f, kept = f, kept, f
        if duplicates is not None:
            duplicates.append((f, kept))
    return out


def _hidden(rel: Path) -> bool:
    return any(part.startswith(".") for part in rel.parts)


def is_recording_csv(path: Path) -> bool:
    """False only for a CSV that is plainly some other table (a header naming neither ``time`` nor a
    sensor), so a folder's take list is not converted; empty or damaged recordings are still taken,
    so the reader can name what is wrong with them. Files named explicitly are always tried."""
    from ..body import SENSORS

    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            head = fh.readline().strip().lstrip("\ufeff")
    except OSError:
        return True
    if not head:
        return True
    fields = [f.strip().strip('"').lower() for f in head.split(",")]
    return fields[0] == "time" or any(f.split(".")[0] in {s.lower() for s in SENSORS} for f in fields)

"""Small helpers shared by the Hydra experiments in this folder (nothing nmpc-specific).

Every writer here is atomic: it writes a temporary file in the destination folder and then
`os.replace`s it over the destination, so a reader (or a run killed half-way) never sees a
half-written file, and an older file survives until the new one is complete. Parent folders
are created as needed. Only `experiments/` imports Hydra; the library `nmpc_jax` never does.

    enable_x64()                          turn on float64 in JAX (call it first, in the entry point)
    compile_cache(folder)                 JAX's persistent compilation cache in `folder` (None: off)
    default_compile_cache()               $NMPC_JAX_COMPILE_CACHE, else outputs/.jax_cache
    output_dir()                          Hydra's run folder, or the current folder outside Hydra
    write_text(path, text)                a UTF-8 text file
    write_json(path, obj)                 JSON (numpy values converted, NaN/inf written as null)
    write_figure(path, fig)               a matplotlib figure, format from the file suffix
    write_npz(path, **arrays)             numpy arrays (np.savez_compressed)
    claim(path, text)                     create a file only if none exists: True for one process
    run_folder(outdir)                    a context: complete.json written last, at a clean exit
    markdown_table(rows, columns)         a Markdown table of a list of dicts, as a string
    write_table(rows, csv_path, md_path)  the same rows as CSV and as a Markdown table
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import pathlib
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np

PathLike = str | os.PathLike

# jax logs at INFO that it found no TPU library on every start; Hydra's job logging shows INFO,
# so every run began with that line. Only its warnings and errors are worth a run's log.
logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)

# A cell formatter for `markdown_table`: a format spec such as ".2e", or a callable.
Formatter = str | Callable[[Any], str]


def enable_x64() -> None:
    """Turn on 64-bit floats in JAX for this process (idempotent).

    Call it at the start of an experiment's entry point, before any array is created; the
    library itself never changes JAX's global configuration.
    """
    import jax

    jax.config.update("jax_enable_x64", True)


# The folder of JAX's persistent compilation cache when neither the config key `compile_cache`
# nor the environment variable names one: beside the runs' folders (outputs/ is git-ignored),
# relative to the folder a run is started from, as Hydra's `hydra.run.dir`.
DEFAULT_COMPILE_CACHE = "outputs/.jax_cache"
# A folder for every run that does not set `compile_cache` itself (the tests set it), or "off".
COMPILE_CACHE_ENV = "NMPC_JAX_COMPILE_CACHE"
# Cache every program, however fast it compiled (JAX's default, 1 s, leaves out most of the
# programs of a run; docs/campaigns.md measures both) and whatever its size.
CACHE_MIN_COMPILE_TIME_S = 0.0
CACHE_MIN_ENTRY_BYTES = 0


def default_compile_cache() -> str | None:
    """The default of the `compile_cache` config key (the resolver `${jax_compile_cache:}` of
    conf/*.yaml): $NMPC_JAX_COMPILE_CACHE if set (a folder, or `off`: None), else
    DEFAULT_COMPILE_CACHE."""
    value = os.environ.get(COMPILE_CACHE_ENV, "").strip()
    if not value:
        return DEFAULT_COMPILE_CACHE
    return None if value.lower() == "off" else value


def compile_cache(folder: PathLike | None) -> pathlib.Path | None:
    """Point JAX's persistent compilation cache at `folder` (created when first written; a
    relative path is taken from the current folder), or switch it off (None). Returns the
    absolute folder, or None.

    Every compiled program is then written there and read back by any later process that
    compiles the same program (JAX's key: the HLO, JAX and XLA versions, the backend, the
    flags; not the CPU model, so nodes of different CPUs are best given folders of their own),
    so a rerun, a multirun's jobs and a campaign's shards skip the XLA compile (tracing and
    lowering remain). Idempotent; a second call with
    another folder moves the cache. Call it from an entry point (the library never changes
    JAX's global configuration): `track.main_guarded` does, with the config's `compile_cache`.
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    path = None if folder is None else pathlib.Path(folder).expanduser().absolute()
    target = None if path is None else str(path)
    if jax.config.jax_compilation_cache_dir != target:
        cc.reset_cache()  # the next compile opens the cache at the new folder
        jax.config.update("jax_compilation_cache_dir", target)
    if path is not None:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_TIME_S)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", CACHE_MIN_ENTRY_BYTES)
    return path


def output_dir() -> pathlib.Path:
    """The folder to write results to: Hydra's runtime output folder (`hydra.run.dir`, or the
    job's folder in a multirun) inside a `@hydra.main` app, else the current working folder."""
    from hydra.core.hydra_config import HydraConfig

    try:
        return pathlib.Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # "HydraConfig was not set": not running under @hydra.main
        return pathlib.Path.cwd()


@contextlib.contextmanager
def _atomic_open(path: PathLike, binary: bool) -> Iterator[io.IOBase]:
    """Open a temporary file next to `path`; on a clean exit it replaces `path`, else it is
    removed. The file gets the usual permissions (0o666 less the umask)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        mode = "wb" if binary else "w"
        kwargs = {} if binary else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: PathLike, text: str) -> pathlib.Path:
    """Write `text` (UTF-8, line endings as given) to `path` atomically; return the path."""
    with _atomic_open(path, binary=False) as f:
        f.write(text)
    return pathlib.Path(path)


def jsonable(obj: Any) -> Any:
    """`obj` with numpy/JAX scalars and arrays as Python values, paths as strings, tuples as
    lists and non-finite floats as None (JSON has no NaN or infinity)."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if hasattr(obj, "__array__") and not isinstance(obj, str):
        return jsonable(np.asarray(obj).tolist())
    return obj


def write_json(path: PathLike, obj: Any) -> pathlib.Path:
    """Write `obj` as indented JSON to `path` atomically (see `jsonable` for the conversions);
    return the path."""
    text = json.dumps(jsonable(obj), indent=2, ensure_ascii=False, allow_nan=False)
    return write_text(path, text + "\n")


def write_figure(path: PathLike, fig, **savefig_kwargs) -> pathlib.Path:
    """Save a matplotlib figure to `path` atomically, in the format of the suffix (".png", …)."""
    fmt = pathlib.Path(path).suffix.lstrip(".") or "png"
    with _atomic_open(path, binary=True) as f:
        fig.savefig(f, format=fmt, **savefig_kwargs)
    return pathlib.Path(path)


def write_npz(path: PathLike, **arrays) -> pathlib.Path:
    """Save numpy arrays to `path` (compressed .npz) atomically; return the path."""
    with _atomic_open(path, binary=True) as f:
        np.savez_compressed(f, **arrays)
    return pathlib.Path(path)


def claim(path: PathLike, text: str = "") -> bool:
    """Create `path` with `text` if no file is there (O_CREAT | O_EXCL, atomic on local and
    NFS file systems): True for the one process that created it, False for every other.
    Parent folders are created as needed."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    return True


COMPLETE = "complete.json"


def is_complete(outdir: PathLike) -> bool:
    """Whether `outdir` holds a finished run (its `complete.json` marker, written last)."""
    return (pathlib.Path(outdir) / COMPLETE).is_file()


@contextlib.contextmanager
def run_folder(outdir: PathLike) -> Iterator[pathlib.Path]:
    """A run's folder, consistent as a whole: on entry a stale `complete.json` is removed (a
    rerun into the same folder is unfinished until it ends); on a clean exit `complete.json`
    is written last, listing every file of the folder with its size. On an exception nothing
    is written, so a folder without the marker is an interrupted run (every file in it is still
    whole: each writer here is atomic) and a folder with it is finished."""
    outdir = pathlib.Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(outdir / COMPLETE)
    yield outdir
    files = sorted(
        str(p.relative_to(outdir))
        for p in outdir.rglob("*")
        if p.is_file() and p.name != COMPLETE and not p.name.endswith(".tmp")
    )
    sizes = {name: (outdir / name).stat().st_size for name in files}
    write_json(outdir / COMPLETE, {"complete": True, "files": sizes})


def _columns(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None) -> list[str]:
    if columns is not None:
        return list(columns)
    seen: dict[str, None] = {}
    for row in rows:
        seen.update(dict.fromkeys(row))
    return list(seen)


def _cell(value: Any, fmt: Formatter | None) -> str:
    if value is None or (isinstance(value, (float, np.floating)) and math.isnan(value)):
        return "–"
    if callable(fmt):
        text = fmt(value)
    elif fmt is not None:
        text = format(value, fmt)
    elif isinstance(value, (float, np.floating)):
        text = f"{value:.3g}"
    else:
        text = str(value)
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str] | None = None,
    formats: Mapping[str, Formatter] | None = None,
) -> str:
    """A GitHub-flavoured Markdown table of `rows` (one dict per row).

    columns: the keys to show, in order (default: every key, in order of first appearance).
    formats: per column a format spec (".2e") or a callable; floats default to ".3g". A missing
    value, None or NaN shows as "–". Numbers are right-aligned.
    """
    cols = _columns(rows, columns)
    formats = formats or {}
    body = [[_cell(row.get(c), formats.get(c)) for c in cols] for row in rows]

    def numeric(c: str) -> bool:
        values = [row.get(c) for row in rows if row.get(c) is not None]
        return bool(values) and all(
            isinstance(v, (int, float, np.number)) and not isinstance(v, (bool, np.bool_))
            for v in values
        )

    align = ["---:" if numeric(c) else ":---" for c in cols]
    lines = ["| " + " | ".join(cols) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def write_table(
    rows: Sequence[Mapping[str, Any]],
    csv_path: PathLike | None,
    md_path: PathLike | None,
    columns: Sequence[str] | None = None,
    formats: Mapping[str, Formatter] | None = None,
) -> str:
    """Write `rows` (one dict per row) as CSV and as a Markdown table, each atomically; either
    path may be None to skip that file. Returns the Markdown text.

    The CSV has a header row and full precision (floats as `repr`); None is an empty cell.
    `columns` and `formats` are as in `markdown_table` (formats apply to the Markdown only).
    """
    cols = _columns(rows, columns)
    if csv_path is not None:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({c: ("" if row.get(c) is None else row.get(c)) for c in cols})
        write_text(csv_path, buf.getvalue())
    md = markdown_table(rows, cols, formats)
    if md_path is not None:
        write_text(md_path, md)
    return md

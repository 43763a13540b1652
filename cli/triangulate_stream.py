"""`flatport triangulate` over many files: globs of CSV or Parquet observations, streamed through Dask.

The i-th left file (sorted by name) pairs with the i-th right file; within a pair, a point is triangulated when
its id is in both files (in the left file's order), as for a single pair. Each pair is one task (read, join,
triangulate); results are written in file order, a window of tasks at a time, to one CSV or Parquet file, so
memory holds a few file pairs, not the archive. With --scheduler ADDRESS the tasks run on that dask.distributed
cluster (every worker must see the files); otherwise on this machine's threads.
"""

import contextlib
import glob
import os
import sys
from pathlib import Path

import numpy as np

OBS_COLUMNS = ("u_left", "v_left", "u_right", "v_right")
OUT_COLUMNS = ("id", "x", "y", "z", "gap", "err_left", "err_right", "valid")


def is_many(args):
    """True when the inputs ask for the streamed path: a glob, Parquet files, or a scheduler."""
    names = (args.left, args.right)
    return bool(args.scheduler) or any(any(c in s for c in "*?[") or s.endswith(".parquet") for s in names)


def expand(pattern, flag):
    files = sorted(glob.glob(pattern))
    if not files:
        raise FileNotFoundError(f"{flag} {pattern}: no file matches")
    for f in files:
        if Path(f).suffix.lower() not in (".csv", ".parquet"):
            raise ValueError(f"{flag} {f}: expected .csv or .parquet files")
    return files


def read_table(path):
    """(ids, pixels (N, 2)) of an id,u,v CSV or Parquet file; ValueError naming the file. Ids are text from
    a CSV; a Parquet file's integer ids stay integers (joining on them is much faster than on strings)."""
    import pandas as pd

    if path.lower().endswith(".parquet"):
        import pyarrow.parquet as pq

        try:
            t = pq.read_table(path, columns=["id", "u", "v"]).to_pandas()
        except (KeyError, ValueError, OSError) as err:
            raise ValueError(f"{path}: not a Parquet table with columns id, u, v ({err})") from err
    else:
        try:
            t = pd.read_csv(
                path,
                names=["id", "u", "v"],
                comment="#",
                skip_blank_lines=True,
                dtype={"id": str},
                na_values=["nan", ""],
                keep_default_na=False,
                skipinitialspace=True,
            )
        except (pd.errors.ParserError, ValueError) as err:
            raise ValueError(f"{path}: {err}") from err
        if len(t) and str(t.iloc[0, 0]).strip().lower() == "id":
            t = t.iloc[1:]
    ids = t["id"].to_numpy()
    if ids.dtype.kind not in "iu":
        ids = t["id"].astype(str).str.strip().to_numpy()
    try:
        uv = t[["u", "v"]].astype(np.float64).to_numpy()
    except ValueError as err:
        raise ValueError(f"{path}: u and v must be numbers ({err})") from err
    if ids.dtype.kind not in "iu" and len(ids) and (ids == "").any():
        raise ValueError(f"{path}: empty id in row {int(np.argmax(ids == '')) + 1}")
    dup = pd.Index(ids).duplicated()
    if dup.any():
        raise ValueError(f"{path}: id {ids[dup][0]!r} appears more than once")
    return ids, uv


def read_pair(pair):
    """The joined observations of one (left file, right file) pair as a pandas table."""
    import pandas as pd

    (ids_l, uv_l), (ids_r, uv_r) = read_table(pair[0]), read_table(pair[1])
    if (ids_l.dtype.kind in "iu") != (ids_r.dtype.kind in "iu"):  # one file's ids are text: compare as text
        ids_l, ids_r = ids_l.astype(str), ids_r.astype(str)
    index_r = pd.Index(ids_r).get_indexer(ids_l)
    both = index_r >= 0
    r = index_r[both]
    cols = dict(
        id=ids_l[both], u_left=uv_l[both, 0], v_left=uv_l[both, 1], u_right=uv_r[r, 0], v_right=uv_r[r, 1]
    )
    table = pd.DataFrame(cols)
    table["id"] = table["id"].astype(object)  # one id type across pairs (the declared meta)
    return table


def _meta():
    import pandas as pd

    return pd.DataFrame(
        {"id": pd.Series(dtype=object), **{c: pd.Series(dtype=np.float64) for c in OBS_COLUMNS}}
    )


def _write_parts(out, parts_iter):
    """Write pandas result tables, in order, to `out` (.csv or .parquet) via a temporary file + rename."""
    from flatport import atomic

    out = Path(out)
    tmp = atomic.temporary_beside(out)
    n = n_ok = 0
    try:
        if out.suffix.lower() == ".parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            writer = None
            for part in parts_iter:
                table = pa.Table.from_pandas(part, preserve_index=False)
                if writer is None:
                    writer = pq.ParquetWriter(tmp, table.schema)
                elif table.schema != writer.schema:
                    try:
                        table = table.cast(writer.schema)
                    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, ValueError) as err:
                        raise ValueError(
                            f"the files' ids are of different types (numbers and text): {err}"
                        ) from err
                writer.write_table(table)
                n, n_ok = n + len(part), n_ok + int(part["valid"].sum())
            if writer is not None:
                writer.close()
        else:
            with open(tmp, "w", newline="") as f:
                f.write(",".join(OUT_COLUMNS) + "\n")
                for part in parts_iter:
                    part = part.assign(valid=part["valid"].astype(int))
                    part.to_csv(f, header=False, index=False, na_rep="nan", float_format="%.17g")
                    n, n_ok = n + len(part), n_ok + int(part["valid"].sum())
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return n, n_ok


def run_many(args, rig):
    import dask
    import dask.dataframe as dd

    from flatport import reconstruct

    if args.pairs:
        raise ValueError("--pairs needs one --left/--right file pair (ids are matched within a pair)")
    if Path(args.out).suffix.lower() not in (".csv", ".parquet"):
        raise ValueError(
            f"--out {args.out}: with globs or Parquet input the output is a .csv or .parquet file"
        )
    lefts, rights = expand(args.left, "--left"), expand(args.right, "--right")
    if len(lefts) != len(rights):
        raise ValueError(
            f"--left matches {len(lefts)} files and --right {len(rights)}: they pair by sorted name"
        )
    from flatport.reconstruct._dask import dask_client

    # one client helper for triangulate and dense (an ADDRESS, or "local": a LocalCluster of this machine)
    with dask_client(args.scheduler) if args.scheduler else contextlib.nullcontext() as client:
        obs = dd.from_map(read_pair, list(zip(lefts, rights, strict=True)), meta=_meta())
        res = reconstruct.triangulate_frame(rig, obs, method=args.method, sigma_px=args.sigma_px)
        res = res[list(OUT_COLUMNS)]
        window = max(2, 2 * (len(client.scheduler_info()["workers"]) if client else os.cpu_count() or 2))

        def parts():
            for start in range(0, res.npartitions, window):
                stop = min(res.npartitions, start + window)
                yield from dask.compute(*(res.get_partition(i) for i in range(start, stop)))
                if not args.quiet:
                    print(f"\rtriangulate: {stop}/{res.npartitions} file pairs", end="", file=sys.stderr)
            if not args.quiet:
                print(file=sys.stderr)

        n, n_ok = _write_parts(args.out, parts())
    print(f"triangulate: {n_ok}/{n} valid points from {len(lefts)} file pairs -> {args.out}")
    return 0

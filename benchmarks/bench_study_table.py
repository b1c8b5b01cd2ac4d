"""Why a study's table is CSV: stdlib CSV (repr floats) against Parquet (pyarrow) for a
table like points.csv (23 columns: ints, strings, full-precision floats).

Run (pyarrow is not a dependency of ehs-bench: use a scratch venv):
    python3 -m venv /tmp/pq && /tmp/pq/bin/pip install numpy pyarrow
    /tmp/pq/bin/python benchmarks/bench_study_table.py [ROWS ...]   (default 1000 10000 100000)
Prints write and read time (best of 5), file size and whether every value read back exactly,
per format, and each module's import cost in a fresh interpreter.
"""

import csv
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

OUT = tempfile.mkdtemp(prefix="bench-table-")
REPEATS = 5
CONTROLLERS = np.array(["clf", "blf", "blf_hgdob"])
PARAMS = ["p_mass", "p_gain", "p_noise", "p_delay"]
METRICS = [
    f"m_{n}"
    for n in (
        "rms_err",
        "max_err",
        "settle_t",
        "overshoot",
        "ctrl_effort",
        "ctrl_peak",
        "barrier_min",
        "dob_err",
        "energy",
        "jerk_rms",
        "track_iae",
        "track_ise",
    )
]
COUNTERS = ["n_steps", "n_violations"]


def build_table(n, seed=12345):
    rng = np.random.default_rng(seed)
    cols = {}
    cols["index"] = np.arange(n, dtype=np.int64)
    cols["sample"] = rng.integers(0, 1000, n, dtype=np.int64)
    cols["controller"] = CONTROLLERS[rng.integers(0, 3, n)].astype(object)
    cols["status"] = np.where(rng.random(n) < 0.95, "completed", "tripped").astype(object)
    for p in PARAMS:
        cols[p] = rng.uniform(0.1, 10.0, n)
    for m in METRICS:
        # log-uniform over many decades -> values like 1.234567890123e-4, full float64 precision
        cols[m] = 10.0 ** rng.uniform(-8, 3, n) * rng.choice([-1.0, 1.0], n)
    cols["n_steps"] = rng.integers(1000, 200000, n, dtype=np.int64)
    cols["n_violations"] = rng.integers(0, 50, n, dtype=np.int64)
    cols["log_path"] = np.array(
        [
            f"logs/montecarlo/{c}-p{i:06d}-s{s}.mcap"
            for i, c, s in zip(cols["index"], cols["controller"], cols["sample"], strict=False)
        ],
        dtype=object,
    )
    return cols


def kind(arr):
    if arr.dtype == object:
        return "str"
    if arr.dtype.kind == "f":
        return "float"
    return "int"


# ---------------- CSV (stdlib) ----------------
def write_csv(path, cols):
    names = list(cols)
    kinds = [kind(cols[c]) for c in names]
    # convert to python objects column-wise; repr(float) is the shortest round-trip string
    pycols = []
    for c, k in zip(names, kinds, strict=False):
        lst = cols[c].tolist()
        if k == "float":
            lst = [repr(x) for x in lst]
        pycols.append(lst)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        w.writerows(zip(*pycols, strict=False))


def read_csv(path, schema):
    """schema: dict name -> kind. Returns dict of numpy arrays."""
    with open(path, newline="") as f:
        r = csv.reader(f)
        names = next(r)
        rows = list(r)
    cols_t = list(zip(*rows, strict=False)) if rows else [() for _ in names]
    out = {}
    for name, raw in zip(names, cols_t, strict=False):
        k = schema[name]
        if k == "float":
            out[name] = np.array([float(x) for x in raw], dtype=np.float64)
        elif k == "int":
            out[name] = np.array([int(x) for x in raw], dtype=np.int64)
        else:
            out[name] = np.array(raw, dtype=object)
    return out


# ---------------- Parquet ----------------
def to_arrow(cols):
    return pa.table(
        {
            c: pa.array(v) if v.dtype != object else pa.array(v.tolist(), pa.string())
            for c, v in cols.items()
        }
    )


def write_parquet(path, cols, compression):
    pq.write_table(to_arrow(cols), path, compression=compression)


def read_parquet(path):
    t = pq.read_table(path)
    out = {}
    for name in t.column_names:
        col = t.column(name)
        if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            out[name] = col.to_numpy()  # object array of str
        else:
            out[name] = col.to_numpy()
    return out


# ---------------- helpers ----------------
def best_of(fn, repeats=REPEATS):
    best = float("inf")
    res = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = fn()
        dt = time.perf_counter() - t0
        best = min(best, dt)
    return best, res


def check_exact(orig, back):
    """Returns (floats_exact, all_columns_equal, n_float_values_checked)."""
    floats_ok = True
    all_ok = True
    nf = 0
    for c, a in orig.items():
        b = back[c]
        if a.dtype.kind == "f":
            nf += a.size
            # bitwise comparison (catches -0.0 vs 0.0 and any last-ulp drift)
            ok = b.dtype == np.float64 and np.array_equal(a.view(np.uint64), b.view(np.uint64))
            floats_ok &= ok
        else:
            ok = list(a.tolist()) == list(np.asarray(b).tolist())
        all_ok &= bool(ok)
    return floats_ok, all_ok, nf


def import_cost(python=sys.executable, repeats=REPEATS):
    def run(code):
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run([python, "-c", code], check=True)
            best = min(best, time.perf_counter() - t0)
        return best

    base = run("pass")
    np_t = run("import numpy")
    csv_t = run("import csv")
    pq_t = run("import pyarrow.parquet")
    # -X importtime cumulative for top-level pyarrow.parquet
    p = subprocess.run(
        [python, "-X", "importtime", "-c", "import pyarrow.parquet"],
        capture_output=True,
        text=True,
        check=True,
    )
    cum_us = None
    for line in p.stderr.splitlines():
        parts = [s.strip() for s in line.split("|")]
        if len(parts) == 3 and parts[2] == "pyarrow.parquet":
            cum_us = int(parts[1])
    return base, csv_t, np_t, pq_t, cum_us


def fmt_size(b):
    return f"{b / 1024:.1f} KiB" if b < 1024**2 else f"{b / 1024**2:.2f} MiB"


def main():
    sizes = [int(s) for s in sys.argv[1:]] or [1_000, 10_000, 100_000]
    os.makedirs(OUT, exist_ok=True)
    print(
        f"python {sys.version.split()[0]}, numpy {np.__version__}, pyarrow {pa.__version__}, "
        f"best of {REPEATS}"
    )
    rows = []
    for n in sizes:
        cols = build_table(n)
        schema = {c: kind(v) for c, v in cols.items()}
        # CSV
        path = f"{OUT}/t{n}.csv"
        tw, _ = best_of(lambda p=path, c=cols: write_csv(p, c))
        tr, back = best_of(lambda p=path, sc=schema: read_csv(p, sc))
        fe, ae, nf = check_exact(cols, back)
        rows.append((n, "csv (stdlib, repr)", tw, os.path.getsize(path), tr, fe, ae))
        # Parquet
        for comp in ("snappy", "zstd", "none"):
            path = f"{OUT}/t{n}.{comp}.parquet"
            tw, _ = best_of(lambda p=path, c=cols, z=comp: write_parquet(p, c, z))
            tr, back = best_of(lambda p=path: read_parquet(p))
            fe, ae, nf = check_exact(cols, back)
            rows.append((n, f"parquet {comp}", tw, os.path.getsize(path), tr, fe, ae))
        print(f"  n={n}: {len(cols)} columns, {nf} float values checked", flush=True)

    hdr = (
        f"{'rows':>7} | {'format':<20} | {'write ms':>9} | {'size':>11} | {'read ms':>9} | "
        f"{'floats exact':>12} | {'all cols eq':>11}"
    )
    print()
    print(hdr)
    print("-" * len(hdr))
    for n, fmt, tw, sz, tr, fe, ae in rows:
        print(
            f"{n:>7} | {fmt:<20} | {tw * 1e3:>9.2f} | {fmt_size(sz):>11} | {tr * 1e3:>9.2f} | "
            f"{str(fe):>12} | {str(ae):>11}"
        )

    base, csv_t, np_t, pq_t, cum_us = import_cost()
    print()
    print("fresh-interpreter import cost (best of 5, wall, minus `python -c pass`):")
    print(f"  python -c pass          : {base * 1e3:7.1f} ms (baseline)")
    print(f"  import csv              : {(csv_t - base) * 1e3:7.1f} ms")
    print(f"  import numpy            : {(np_t - base) * 1e3:7.1f} ms")
    print(f"  import pyarrow.parquet  : {(pq_t - base) * 1e3:7.1f} ms (includes numpy)")
    if cum_us is not None:
        print(f"  -X importtime cumulative pyarrow.parquet: {cum_us / 1e3:.1f} ms (single run)")


if __name__ == "__main__":
    main()

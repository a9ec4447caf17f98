"""The machine's practical floating-point peak: a large matrix product with NumPy's BLAS.

A GEMM of n x n matrices costs 2 n^3 flops and runs close to the cores' SIMD FMA peak,
on all the cores BLAS is allowed to use (OPENBLAS_NUM_THREADS / OMP_NUM_THREADS, or
all of them). It is the ceiling against which tools/bench.py reports the share of
peak its kernels reach; their scalar, branchy, sqrt/divide/cos-heavy code cannot
reach it, the share says how far below it they sit.

    python tools/peak_flops.py [--n 4096] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def blas_threads() -> int | None:
    """Threads of NumPy's BLAS if threadpoolctl is installed, else from the environment."""
    try:
        from threadpoolctl import threadpool_info
        n = [i.get("num_threads") for i in threadpool_info() if i.get("user_api") == "blas"]
        return int(n[0]) if n else None
    except Exception:
        for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            if os.environ.get(k):
                return int(os.environ[k])
        return os.cpu_count()


def gemm_gflops(n: int = 4096, dtype=np.float32, repeats: int = 5) -> dict:
    """Median, min and max GFLOP/s of ``a @ b`` for n x n matrices of ``dtype``."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n)).astype(dtype)
    b = rng.standard_normal((n, n)).astype(dtype)
    c = np.empty((n, n), dtype=dtype)
    np.matmul(a, b, out=c)                       # warm-up (threads, page faults)
    rates = []
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        np.matmul(a, b, out=c)
        rates.append(2.0 * n ** 3 / (time.perf_counter() - t) / 1e9)
    return {"dtype": np.dtype(dtype).name, "n": n, "gflops": float(np.median(rates)),
            "min": float(min(rates)), "max": float(max(rates)), "repeats": rates,
            "threads": blas_threads()}


def measure(n: int = 4096, repeats: int = 5) -> dict:
    """float32 and float64 GEMM peaks."""
    return {"float32": gemm_gflops(n, np.float32, repeats), "float64": gemm_gflops(n, np.float64, repeats)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=4096, help="matrix size (default 4096)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args(argv)
    res = measure(args.n, args.repeats)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        for r in res.values():
            print(f"{r['dtype']}: {r['gflops']:.1f} GFLOP/s (min {r['min']:.1f}, max {r['max']:.1f}; "
                  f"n = {r['n']}, BLAS threads {r['threads']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

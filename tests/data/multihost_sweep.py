"""The small sweep of tests/test_multihost.py, and one process of its multi-process run.

    JAX_PLATFORMS=cpu python tests/data/multihost_sweep.py COORDINATOR NUM_PROCESSES PROCESS_ID OUT \\
        [--shape SHAPE.npz] [--hold-after K]

sets the process up as an entry point does (``jaxves.runtime.configure``:
float64, compilation cache in $JAXVES_CACHE_DIR), joins the job
(``jax.distributed.initialize``) and runs the sweep into OUT (continued if it
exists), printing "process P: saved chunk K" after every chunk. --shape: the
initial shape (arrays r, z; default: the stress-free shape, computed by every
process). --hold-after K: every process then waits in ``on_chunk`` after
chunk K, so that the test can kill the job mid-sweep. Imported, it gives the
same sweep (``run``) to the single-process reference.
"""
import argparse
import time

import jax
import numpy as np

import jaxves
from jaxves import pulses, runtime, sweep

T_END = 2.0
NUMERICS = jaxves.Numerics(n=12, dt=0.1, compile="quick")  # quick compile: every process of every job compiles
BASE = jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=0.1)
GRID = {"width": np.array([0.72, 0.75, 0.78]), "beta": np.array([1.0, 1e4])}  # beta = 1e4 blows up
CHUNK_SIZE = 2  # 6 members: 3 chunks


def run(out, shape=None, on_chunk=None):
    """The sweep, into ``out`` (continued if it exists), from ``shape`` (default stress-free)."""
    return sweep.run_sweep(BASE, pulses.unipolar, GRID, T_END, NUMERICS, out, shape=shape, chunk_size=CHUNK_SIZE,
                           on_chunk=on_chunk)


def main(argv=None):
    p = argparse.ArgumentParser(description="one process of the multi-process sweep of tests/test_multihost.py")
    p.add_argument("coordinator")
    p.add_argument("num_processes", type=int)
    p.add_argument("process_id", type=int)
    p.add_argument("out")
    p.add_argument("--shape")
    p.add_argument("--hold-after", type=int)
    args = p.parse_args(argv)
    runtime.configure()
    jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                               process_id=args.process_id)
    shape = None
    if args.shape:
        with np.load(args.shape) as f:
            shape = jaxves.Shape(f["r"], f["z"])

    def on_chunk(info):
        print(f"process {args.process_id}: saved chunk {info['chunk']}", flush=True)
        if info["chunk"] == args.hold_after:
            time.sleep(3600)

    run(args.out, shape, on_chunk)
    print(f"process {args.process_id}: done", flush=True)


if __name__ == "__main__":
    main()

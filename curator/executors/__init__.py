"""Parallel work behind one interface: map a function over units (one camera, one view).

Modules:
- `base`: the `Executor` protocol and the executor spec (`local[:N]`, `dask://HOST:PORT`,
  `dask-local:N`) with its checks.
- `local`: in-process and process-pool executors, and `make_executor` for any spec.
- `dask_cluster`: the same units on a Dask cluster (imported only when a spec asks for it).
"""

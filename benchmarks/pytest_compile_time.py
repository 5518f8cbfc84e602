"""A pytest plugin: per test, the seconds JAX spent tracing, lowering and compiling (from JAX's
monitoring events) beside its wall time, one JSON row per test in
$COMPILE_TIME_DIR/rows_<pid>.jsonl (default out/compile_time), so the suite's time can be split
into compilation and execution:

    PYTHONPATH=benchmarks .venv/bin/python -m pytest -p pytest_compile_time -n 2 --dist loadfile tests
    cat out/compile_time/rows_*.jsonl | python -c "import json,sys; r=[json.loads(l) for l in sys.stdin]; \\
        print(sum(x['wall'] for x in r), sum(x['compile'] for x in r))"
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "compile"}
_seconds = dict.fromkeys(EVENTS.values(), 0.0)


def pytest_configure(config) -> None:
    from jax._src import monitoring

    def listen(event: str, duration: float, **_) -> None:
        if event in EVENTS:
            _seconds[EVENTS[event]] += duration
    monitoring.register_event_duration_secs_listener(listen)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    before, t0 = dict(_seconds), time.perf_counter()
    yield
    row = {k: _seconds[k] - before[k] for k in _seconds}
    row.update(wall=time.perf_counter() - t0, test=item.nodeid)
    out = Path(os.environ.get("COMPILE_TIME_DIR", "out/compile_time"))
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"rows_{os.getpid()}.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")

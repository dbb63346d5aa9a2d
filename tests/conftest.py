"""The suite runs under the JAX options every command line sets (wheelleg_mjx.configure_jax).

It runs on as many worker processes as the machine has cores (pytest-xdist, ``-n auto`` in
pyproject.toml), one test module per worker at a time, so that module-scoped fixtures and
jitted functions compile once. Compiling MJX programs dominates the suite's time.

To compile faster, the suite has XLA's CPU compiler skip most of its work: it adds
``--xla_cpu_use_fusion_emitters=false`` (XLA's older fusion emitters, which compile an MJX
program in about two thirds of the time) and ``--xla_backend_optimization_level=0`` (LLVM
without its optimisation passes: another third off; the programs run about twice as slowly,
a small cost at the suite's toy sizes) to ``XLA_FLAGS`` before JAX starts its CPU client,
which reads them. A value of either option already in ``XLA_FLAGS`` stands. The tests'
subprocesses inherit them. The package's commands set neither: their programs compile as
XLA's defaults have them.
"""

from __future__ import annotations

import os

from wheelleg_mjx import configure_jax, with_xla_flag  # importing starts no JAX client

FAST_COMPILE_XLA_FLAGS = (
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_backend_optimization_level=0",
)

_flags = os.environ.get("XLA_FLAGS", "")
for _flag in FAST_COMPILE_XLA_FLAGS:
    _flags = with_xla_flag(_flags, _flag)
os.environ["XLA_FLAGS"] = _flags

configure_jax()

# These modules train with test_train.CONFIG: rollout.make_trainer caches its compiled chunk by
# config, so the three run in one worker and compile it once.
SHARED_TRAINER = ("test_reproduce.py", "test_train.py", "test_time_to_policy.py")
# The modules that compile the most, in order: they start first, so that the workers finish
# together rather than one waiting on the last long module.
LONGEST_FIRST = (
    *SHARED_TRAINER,
    "test_sharding.py",
    "test_benchmark.py",
    "test_model.py",
    "test_env.py",
)


def _module(nodeid: str) -> str:
    return nodeid.split("::", 1)[0].rsplit("/", 1)[-1]


def _group(nodeid: str) -> str:
    module = _module(nodeid)
    return "shared-trainer" if module in SHARED_TRAINER else module


def pytest_collection_modifyitems(items) -> None:
    """Longest modules first (a stable sort: within a module, the file's order)."""
    rank = {m: i for i, m in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(_module(item.nodeid), len(rank)))


def pytest_xdist_make_scheduler(config, log):
    """Whole modules (and the shared-trainer group) go to one worker each."""
    from xdist.scheduler import LoadScopeScheduling

    class ModuleScheduling(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return _group(nodeid)

    return ModuleScheduling(config, log)

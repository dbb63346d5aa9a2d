"""The suite runs under the JAX options every command line sets (wheelleg_mjx.configure_jax).

It runs on as many worker processes as the machine has cores (pytest-xdist, ``-n auto`` in
pyproject.toml), one test module per worker at a time, so that module-scoped fixtures and
jitted functions compile once. Compiling MJX programs dominates the suite's time.

To compile faster, the suite turns off XLA's CPU fusion emitters
(``--xla_cpu_use_fusion_emitters=false`` added to ``XLA_FLAGS`` before JAX starts its CPU
client, which reads them; a value of that option already in ``XLA_FLAGS`` stands). It roughly
halves the compile of an MJX program on the CPU; the tests' subprocesses inherit it. The
package's commands do not set it: their programs compile as XLA's defaults have them.
"""

from __future__ import annotations

import os

FAST_COMPILE_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"


def with_flag(flags: str, flag: str) -> str:
    """``flags`` with ``flag`` added, unless they set that option already."""
    name = flag.split("=")[0]
    if any(f.split("=")[0] == name for f in flags.split()):
        return flags
    return f"{flags} {flag}".strip()


os.environ["XLA_FLAGS"] = with_flag(os.environ.get("XLA_FLAGS", ""), FAST_COMPILE_XLA_FLAG)

from wheelleg_mjx import configure_jax  # noqa: E402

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

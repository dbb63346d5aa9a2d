"""Tests of the NumPy-only policy file and its agreement with the JAX greedy policy."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from wheelleg_mjx import nrbf, symmetry
from wheelleg_mjx.params import LearnerParams
from wheelleg_mjx.policy import Policy, load_policy, save_policy

P = LearnerParams()
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def grid() -> nrbf.Grid:
    return nrbf.make_grid(P.force_scale)


@pytest.fixture()
def weights() -> np.ndarray:
    return np.random.default_rng(0).normal(size=(375, 7)).astype(np.float32)


def _save(path: Path, grid: nrbf.Grid, weights: np.ndarray) -> Path:
    return save_policy(
        path, weights, np.asarray(grid.centres), np.asarray(grid.widths), P.force_scale, P.nu
    )


def test_round_trip(tmp_path: Path, grid: nrbf.Grid, weights: np.ndarray) -> None:
    out = _save(tmp_path, grid, weights)
    assert out == tmp_path / "policy.npz" and out.is_file()
    for source in (tmp_path, out):
        pol = load_policy(source)
        np.testing.assert_array_equal(pol.weights, weights)
        np.testing.assert_array_equal(pol.centres, grid.centres)
        np.testing.assert_array_equal(pol.widths, grid.widths)
        assert pol.force_scale == P.force_scale and pol.nu == P.nu
        assert not pol.weights.flags.writeable
    with np.load(out) as z:
        assert set(z.files) == {
            "weights",
            "centres",
            "widths",
            "force_scale",
            "nu",
            "format_version",
        }
    named = _save(tmp_path / "sub" / "my_policy.npz", grid, weights)
    assert named.name == "my_policy.npz" and named.is_file()


def test_act_agrees_with_jax_greedy(grid: nrbf.Grid, weights: np.ndarray, tmp_path) -> None:
    pol = load_policy(_save(tmp_path, grid, weights))
    rng = np.random.default_rng(1)
    fx = rng.normal(scale=30.0, size=(200, 4)).astype(np.float32)
    beta = rng.uniform(-0.5, 0.5, size=200).astype(np.float32)
    s = symmetry.symmetric_state(jnp.asarray(fx), jnp.asarray(beta), P.nu, xp=jnp)
    a_sym = nrbf.greedy_action(jnp.asarray(weights), s, grid)
    a_jax = np.asarray(symmetry.physical_action(a_sym, jnp.asarray(beta), xp=jnp))
    q = np.sort(np.asarray(nrbf.q_values(jnp.asarray(weights), s, grid)), axis=-1)
    clear = (q[:, -1] - q[:, -2]) > 1e-4  # float32 (JAX) and float64 (NumPy) agree on these
    assert clear.sum() >= 195
    a_np = np.array([pol.act(fx[k], float(beta[k])) for k in range(200)])
    assert all(isinstance(pol.act(fx[k], float(beta[k])), int) for k in range(3))
    np.testing.assert_array_equal(a_np[clear], a_jax[clear])
    assert len(set(a_np.tolist())) > 2 and (beta < 0).any() and (beta > 0).any()


def test_act_mirrors_back_for_negative_beta(grid: nrbf.Grid) -> None:
    w = np.zeros((375, 7))
    w[:, 1] = 1.0  # paper action 2 is best everywhere in the symmetric frame
    pol = Policy(w, np.asarray(grid.centres), np.asarray(grid.widths), P.force_scale, P.nu)
    fx = [5.0, -3.0, 12.0, 0.0]
    assert pol.act(fx, 0.1) == 1
    assert pol.act(fx, -0.1) == 2
    np.testing.assert_allclose(pol.q_values(fx, 0.1), [0, 1, 0, 0, 0, 0, 0], atol=1e-12)
    with pytest.raises(ValueError):
        pol.act([1.0, 2.0, 3.0], 0.0)
    with pytest.raises(ValueError):
        pol.act([1.0, 2.0, np.nan, 0.0], 0.0)


def _assert_one_line_value_error(path: Path) -> None:
    with pytest.raises(ValueError) as err:
        load_policy(path)
    assert "\n" not in str(err.value) and str(err.value)


def test_load_missing_file(tmp_path: Path) -> None:
    _assert_one_line_value_error(tmp_path / "nothing.npz")
    _assert_one_line_value_error(tmp_path)  # a directory without policy.npz


def test_load_truncated_file(tmp_path: Path, grid: nrbf.Grid, weights: np.ndarray) -> None:
    out = _save(tmp_path, grid, weights)
    data = out.read_bytes()
    for n in (0, 10, len(data) // 2, len(data) - 30):
        out.write_bytes(data[:n])
        _assert_one_line_value_error(out)


def _write_npz(path: Path, **arrays) -> Path:
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def _good_arrays(grid: nrbf.Grid, weights: np.ndarray) -> dict:
    return dict(
        weights=weights,
        centres=np.asarray(grid.centres),
        widths=np.asarray(grid.widths),
        force_scale=np.float64(P.force_scale),
        nu=np.float64(P.nu),
        format_version=np.int64(1),
    )


@pytest.mark.parametrize(
    "change",
    [
        {"weights": np.zeros((375, 6))},
        {"weights": np.zeros(375 * 7)},
        {"centres": np.zeros((374, 4))},
        {"centres": np.zeros((375, 3))},
        {"widths": np.ones((375, 1))},
        {"nu": np.ones(2)},
        {"widths": np.zeros(375)},
        {"format_version": np.int64(2)},
    ],
)
def test_load_wrong_contents(
    tmp_path: Path, grid: nrbf.Grid, weights: np.ndarray, change: dict
) -> None:
    arrays = _good_arrays(grid, weights)
    load_policy(_write_npz(tmp_path / "ok.npz", **arrays))  # the unchanged file loads
    arrays.update(change)
    _assert_one_line_value_error(_write_npz(tmp_path / "bad.npz", **arrays))


def test_load_non_finite_and_missing_arrays(
    tmp_path: Path, grid: nrbf.Grid, weights: np.ndarray
) -> None:
    arrays = _good_arrays(grid, weights)
    arrays["weights"] = weights.copy()
    arrays["weights"][3, 2] = np.nan
    _assert_one_line_value_error(_write_npz(tmp_path / "nan.npz", **arrays))
    arrays = _good_arrays(grid, weights)
    del arrays["widths"]
    _assert_one_line_value_error(_write_npz(tmp_path / "short.npz", **arrays))
    with pytest.raises(ValueError):
        save_policy(tmp_path / "x.npz", weights[:, :5], grid.centres, grid.widths, 40.0, 80.0)


def _run_without_jax(code: str) -> subprocess.CompletedProcess:
    prelude = "import sys; sys.modules['jax'] = None\n"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [sys.executable, "-c", prelude + code],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_policy_and_symmetry_import_without_jax(
    tmp_path: Path, grid: nrbf.Grid, weights: np.ndarray
) -> None:
    out = _save(tmp_path, grid, weights)
    code = (
        "import wheelleg_mjx.symmetry, wheelleg_mjx.policy\n"
        f"pol = wheelleg_mjx.policy.load_policy({str(out)!r})\n"
        "print(pol.act([1.0, -2.0, 30.0, 4.0], -0.2))\n"
    )
    res = _run_without_jax(code)
    assert res.returncode == 0, res.stderr
    expected = load_policy(out).act([1.0, -2.0, 30.0, 4.0], -0.2)
    assert res.stdout.strip() == str(expected)
    # The check can fail: the JAX learner does not import in the same setting.
    assert _run_without_jax("import wheelleg_mjx.nrbf\n").returncode != 0

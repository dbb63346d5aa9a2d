"""Ctrl-C: noted once, raised the second time; the serial command line prints one line naming
--resume, exits 130, and its run resumes (the MJX trainer's checkpoint: tests/test_train.py)."""

from __future__ import annotations

import gc
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
from test_train import run_cli

from wheelleg_mjx import interrupt
from wheelleg_mjx import train as T


def test_the_first_ctrl_c_is_noted_the_second_raises_and_the_handler_comes_back():
    before = signal.getsignal(signal.SIGINT)
    gc.disable()  # the handler runs at the next bytecode: not inside a collector's callback
    try:
        with interrupt.stop_requests() as stopping:
            assert not stopping()
            os.kill(os.getpid(), signal.SIGINT)
            assert stopping()
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), signal.SIGINT)
    finally:
        gc.enable()
    assert signal.getsignal(signal.SIGINT) is before


def test_ctrl_c_in_the_serial_cli_says_how_to_resume(tmp_path):
    """A real process and a real SIGINT: exit code 130, one line on stderr naming the
    --resume command, no traceback; the command it names then finishes the run."""
    out = tmp_path / "serial"
    cmd = [sys.executable, "-m", "wheelleg_mjx.serial", "--trials", "5000"]
    cmd += ["--max-trial-time", "0.6", "--checkpoint-every", "2", "--out", str(out)]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 240
    for line in proc.stdout:
        if line.startswith("trial 3/5000") or time.monotonic() > deadline:
            break
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    lines = [x for x in err.strip().splitlines() if "warp" not in x.lower()]  # MJX's notes
    assert proc.returncode == interrupt.EXIT_CODE, err
    assert "Traceback" not in err and len(lines) == 1, err
    assert lines[0] == f"interrupted; continue with: python -m wheelleg_mjx.serial --resume {out}"
    last = max(int(p.name) for p in (out / T.CHECKPOINT_DIR).iterdir() if p.name.isdigit())
    r = run_cli("--resume", str(out), "--trials", str(last + 2), module="wheelleg_mjx.serial")
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"resumed {out} at trial {last}" in r.stdout
    trials = [json.loads(x)["trial"] for x in (out / "trials.jsonl").read_text().splitlines()]
    assert trials == list(range(1, last + 3))
    assert pathlib.Path(out / "policy.npz").is_file()

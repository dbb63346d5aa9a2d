"""C MuJoCo's ``mj_step`` as an XLA custom call, so one jitted program runs control and physics.

The serial robot's fast path (:class:`wheelleg_mjx.serial.SerialRobot`) runs a whole decision
period in one ``jax.lax.scan``: the package's jitted control step, then this call, which
copies the commands into a C ``mjData``, calls ``mj_step`` on it and hands back the state the
controller reads (float32, as the jitted step would convert it). No Python runs between two
steps. The handler is a few lines of C++ against XLA's FFI header (shipped with jaxlib) and
MuJoCo's header and library (shipped with the ``mujoco`` wheel); it is compiled with the
system's C++ compiler on first use and cached. :func:`available` says whether that worked.

The model and data are passed as raw pointers baked into the compiled program: the program is
valid only while that ``MjModel`` and ``MjData`` live, and the caller keeps them alive. A
MuJoCo fatal error inside the call ends the process (MuJoCo's default error handler), where
the Python bindings would raise.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import hashlib
import os
import pathlib
import shutil
import subprocess
import tempfile
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

TARGET = "wheelleg_mj_step"

_SOURCE = r"""
#include <cstdint>
#include <mujoco/mujoco.h>
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

// ctrl [nu] in; qpos [nq], qvel [nv], act [na], the bodies' xpos [len(bodies), 3] out.
static ffi::Error MjStep(mjModel* m, mjData* d, ffi::Span<const int64_t> bodies,
                         ffi::Buffer<ffi::F32> ctrl, ffi::ResultBuffer<ffi::F32> qpos,
                         ffi::ResultBuffer<ffi::F32> qvel, ffi::ResultBuffer<ffi::F32> act,
                         ffi::ResultBuffer<ffi::F32> xpos) {
  if ((int64_t)ctrl.element_count() != m->nu || (int64_t)qpos->element_count() != m->nq ||
      (int64_t)qvel->element_count() != m->nv || (int64_t)act->element_count() != m->na ||
      (int64_t)xpos->element_count() != 3 * (int64_t)bodies.size()) {
    return ffi::Error::InvalidArgument("mj_step call: buffer sizes do not match the model");
  }
  const float* u = ctrl.typed_data();
  for (int i = 0; i < m->nu; ++i) d->ctrl[i] = u[i];
  mj_step(m, d);
  float* q = qpos->typed_data();
  for (int i = 0; i < m->nq; ++i) q[i] = (float)d->qpos[i];
  float* v = qvel->typed_data();
  for (int i = 0; i < m->nv; ++i) v[i] = (float)d->qvel[i];
  float* a = act->typed_data();
  for (int i = 0; i < m->na; ++i) a[i] = (float)d->act[i];
  float* x = xpos->typed_data();
  for (size_t b = 0; b < bodies.size(); ++b) {
    for (int k = 0; k < 3; ++k) x[3 * b + k] = (float)d->xpos[3 * bodies[b] + k];
  }
  return ffi::Error::Success();
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(WheellegMjStep, MjStep,
                              ffi::Ffi::Bind()
                                  .Attr<ffi::Pointer<mjModel>>("model")
                                  .Attr<ffi::Pointer<mjData>>("data")
                                  .Attr<ffi::Span<const int64_t>>("bodies")
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());
"""


def _cache_dir() -> pathlib.Path:
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(root) / "wheelleg_mjx"


def _build() -> pathlib.Path:
    """Compile the handler (once per source, jaxlib and MuJoCo version); returns the library."""
    import jaxlib

    mj_dir = pathlib.Path(mujoco.__file__).parent
    libs = sorted(glob.glob(str(mj_dir / "libmujoco.so*")))
    if not libs:
        raise OSError(f"no libmujoco.so in {mj_dir}")
    key = hashlib.sha256(
        "\0".join([_SOURCE, jaxlib.__version__, mujoco.__version__, libs[-1]]).encode()
    ).hexdigest()[:16]
    out = _cache_dir() / f"mj_step_ffi_{key}.so"
    if out.exists():
        return out
    cxx = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
    if cxx is None:
        raise OSError("no C++ compiler (c++ or g++) on PATH")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        src, lib = pathlib.Path(tmp) / "mj_step_ffi.cc", pathlib.Path(tmp) / "lib.so"
        src.write_text(_SOURCE)
        cmd = [
            cxx, "-O2", "-std=c++17", "-shared", "-fPIC",
            f"-I{jax.ffi.include_dir()}", f"-I{mj_dir / 'include'}",
            str(src), "-o", str(lib),
            libs[-1], f"-Wl,-rpath,{mj_dir}",
        ]  # fmt: skip
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise OSError(f"compiling the mj_step call failed:\n{res.stderr[-2000:]}")
        os.replace(lib, out)
    return out


@functools.cache
def _register() -> str | None:
    """Build and register the custom call; returns why it is unavailable, or None."""
    try:
        lib = ctypes.CDLL(str(_build()))
        jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(lib.WheellegMjStep), platform="cpu")
    except (OSError, subprocess.SubprocessError) as e:
        return str(e)
    return None


def available() -> bool:
    """Whether the custom call could be compiled and registered here (it needs a C++ compiler)."""
    return _register() is None


def unavailable_reason() -> str | None:
    return _register()


def mj_step(
    m: mujoco.MjModel, d: mujoco.MjData, bodies: tuple[int, ...], ctrl: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Traced: set ``d.ctrl = ctrl`` ``[nu]``, ``mj_step(m, d)``; returns the new state.

    (qpos ``[nq]``, qvel ``[nv]``, act ``[na]``, xpos of ``bodies`` ``[len(bodies), 3]``), all
    float32. Runs on the CPU backend only; ``m`` and ``d`` must outlive the compiled program.
    """
    if (why := _register()) is not None:
        raise RuntimeError(f"the mj_step custom call is unavailable: {why}")
    f32 = jnp.float32
    out: Any = (
        jax.ShapeDtypeStruct((m.nq,), f32),
        jax.ShapeDtypeStruct((m.nv,), f32),
        jax.ShapeDtypeStruct((m.na,), f32),
        jax.ShapeDtypeStruct((len(bodies), 3), f32),
    )
    return jax.ffi.ffi_call(TARGET, out, has_side_effect=True)(
        jnp.asarray(ctrl, f32),
        model=np.int64(m._address),
        data=np.int64(d._address),
        bodies=np.asarray(bodies, np.int64),
    )

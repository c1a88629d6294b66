# Sourced at the start of every command sent to the GPU machine (the device tool's `run`, carry [".whl", ".gl"]):
#
#   source experiments/device_prefix.sh && bash experiments/release_5k.sh build
#
# That machine is bare at each start: it has jax (CUDA), flax, optax, orbax, numpy and opencv, but no mujoco,
# mujoco-mjx, trimesh or pycolmap, and no GL loader for EGL rendering. This unpacks the loaders carried in .gl,
# installs the wheels carried in .whl into /tmp/site, and exports what the experiments expect: PYTHONPATH (the
# wheels and this checkout), MUJOCO_GL=egl with NVIDIA's EGL vendor file, PYTHON=python3, and a persistent JAX
# compilation cache in /tmp/jax_cache (it outlives a call while the machine stays warm). A second call on a warm
# machine skips the unpacking and the install. `experiments/device_trip.sh prepare` makes .whl and .gl here.
# It is sourced, so it neither sets -e nor exits: a failure returns non-zero and the `&&` stops the command.

_vidbot_device_prefix() {
  local root
  root=$(pwd)
  if [ ! -d "$root/.whl" ] || ! ls "$root"/.whl/*.whl > /dev/null 2>&1; then
    echo "device_prefix: no wheels in $root/.whl (carry \".whl\"; make it here with experiments/device_trip.sh prepare)" >&2
    return 2
  fi
  if [ ! -f /tmp/site/.vidbot_installed ]; then
    if ls "$root"/.gl/*.deb > /dev/null 2>&1; then
      for f in "$root"/.gl/*.deb; do dpkg -x "$f" / || return 1; done
      ldconfig
    else
      echo "device_prefix: no GL loaders in $root/.gl: MuJoCo rendering (EGL) may fail" >&2
    fi
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site \
      "$root"/.whl/*.whl || return 1
    touch /tmp/site/.vidbot_installed
  fi
  export PYTHONPATH="/tmp/site:$root${PYTHONPATH:+:$PYTHONPATH}"
  export PYTHON=${PYTHON:-python3} MUJOCO_GL=egl PYTHONUNBUFFERED=1
  local egl=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
  if [ -f "$egl" ]; then export __EGL_VENDOR_LIBRARY_FILENAMES=$egl; fi
  export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax_cache}
  export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=${JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS:-1}
  python3 -c "import mujoco, mujoco.mjx, jax; print('device_prefix: mujoco', mujoco.__version__, '| jax', \
jax.__version__, '|', jax.devices()[0].device_kind)" || return 1
  nvidia-smi --query-gpu=name,uuid,driver_version --format=csv,noheader 2>/dev/null || true
}
_vidbot_device_prefix

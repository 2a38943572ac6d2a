#!/usr/bin/env bash
# Set up a bare GPU machine that has JAX but lacks some of our dependencies: install the
# carried wheels in .whl/ whose module is not importable there, into /tmp/site.
# Sets MUJOCO_GL (egl where the GL loaders carried in .gl/ make it work). Idempotent: a
# second source (a parallel job, say) finds /tmp/site/.jaxps-setup and installs nothing.
# Usage (in the repo root):  source benchmarks/gpu_setup.sh
# .whl/ is git-ignored: a copy of the working tree sent to the machine must carry it
# (fill it with `pip download --only-binary=:all: --python-version 3.12 --no-deps -d .whl
# mujoco==3.17.0 mujoco-mjx==3.17.0 evosax==0.3.2 ...`, for the machine's Python). The
# setup stops with a message where the pinned wheels are missing.
declare -A module=( [mujoco]=mujoco [mujoco_mjx]=mujoco.mjx [evosax]=evosax [trimesh]=trimesh
  [dotmap]=dotmap [flax]=flax [msgpack]=msgpack [rich]=rich [markdown_it_py]=markdown_it
  [mdurl]=mdurl [pygments]=pygments [pyyaml]=yaml [optax]=optax [chex]=chex [etils]=etils
  [absl_py]=absl [glfw]=glfw [pyopengl]=OpenGL [toolz]=toolz [treescope]=treescope
  [matplotlib]=matplotlib [pillow]=PIL [fonttools]=fontTools [kiwisolver]=kiwisolver
  [contourpy]=contourpy [cycler]=cycler [pyparsing]=pyparsing [python_dateutil]=dateutil )
# the pinned MuJoCo/MJX pair and evosax always come from .whl; the rest only if missing
need=(.whl/mujoco-[0-9]*.whl .whl/mujoco_mjx-*.whl .whl/evosax-*.whl)
for whl in "${need[@]}"; do
  [ -f "$whl" ] || { echo "gpu_setup.sh: no $whl (carry .whl/ with the pinned wheels)" >&2
                     return 1 2>/dev/null || exit 1; }
done
for whl in .whl/*.whl; do
  [ -f /tmp/site/.jaxps-setup ] && break
  name=$(basename "$whl" | cut -d- -f1 | tr 'A-Z' 'a-z')
  mod=${module[$name]:-$name}
  python3 -c "import importlib.util as u, sys; sys.exit(0 if u.find_spec('${mod%%.*}') else 1)" \
    2>/dev/null || need+=("$whl")
done
if [ ! -f /tmp/site/.jaxps-setup ]; then
  printf 'installing %s\n' "${need[@]}" | sort -u
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target /tmp/site $(printf '%s\n' "${need[@]}" | sort -u)
  touch /tmp/site/.jaxps-setup
fi
export PYTHONPATH=/tmp/site:$PWD${PYTHONPATH:+:$PYTHONPATH}
# Offscreen rendering through EGL where the carried loaders make it work, else no GL (the
# rendered frame is then skipped with a message; everything else runs unchanged).
if [ -z "${MUJOCO_GL:-}" ]; then
  if compgen -G ".gl/*.deb" > /dev/null; then
    for f in .gl/*.deb; do dpkg -x "$f" /; done; ldconfig
  fi
  nv=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
  if [ -f "$nv" ]; then export __EGL_VENDOR_LIBRARY_FILENAMES=$nv; fi
  if MUJOCO_GL=egl python3 -c "import mujoco; mujoco.GLContext(8, 8).make_current()" \
      2>/dev/null; then export MUJOCO_GL=egl; else export MUJOCO_GL=glfw; fi
fi
echo "MUJOCO_GL=$MUJOCO_GL"

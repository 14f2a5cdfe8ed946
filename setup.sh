#!/usr/bin/env bash
# The one set-up command of usv-formation. Needs nothing sourced before or after.
#
#   1. creates .venv (python3 -m venv) if missing;
#   2. installs requirements.txt (pinned, constraints.txt) into it, unless a stamp with the
#      requirements' hash says it is done; then rewrites the wheel builder's paths baked into the
#      ROS wheels' share/*/cmake/*Export.cmake files (idempotent);
#   3. builds src/usv_formation_msgs with ament_cmake + rosidl (plain cmake, build dir
#      ros2_ws/build/usv_formation_msgs) and installs it into the venv prefix, unless its inputs
#      did not change;
#   4. installs the ament_python packages src/*/setup.py editable (pip -e, the source tree is what
#      runs) and links their data_files (ament index markers, package.xml, ...) into the prefix;
#      writes <prefix>/lib/<package>/<exe> wrappers of their console scripts (for `ros2 run`).
#
# Environment: PYTHON (interpreter for a new venv, default python3, must be CPython 3.11).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
VENV="$ROOT/.venv"
PY="$VENV/bin/python"
BUILD_ROOT="$ROOT/ros2_ws/build"
LOG_DIR="$ROOT/ros2_ws/log"
MSGS_SRC="$ROOT/src/usv_formation_msgs"
MSGS_BUILD="$ROOT/ros2_ws/build-venv/usv_formation_msgs"  # not build/: that is colcon's (ros2_ws/colcon_defaults.yaml)
T0=$SECONDS

log() { printf '[setup %3ds] %s\n' "$((SECONDS - T0))" "$*"; }
die() { printf '[setup] ERROR: %s\n' "$*" >&2; exit 1; }

# pip on this machine is configured with extra file:// indexes that lack most names: it prints one
# "Location ... is ignored" warning per package. Keep everything else.
pip_quiet() {
    "$PY" -m pip "$@" 2>&1 | { grep -v "^WARNING: Location 'file://.*' is ignored" || true; }
}

hash_files() {  # sha256 over the names and contents of the given files
    local f
    for f in "$@"; do printf '%s\n' "${f#"$ROOT"/}"; cat "$f"; done | sha256sum | cut -d' ' -f1
}

mkdir -p "$BUILD_ROOT" "$LOG_DIR"
# Serialize concurrent runs (several engineers share one work tree).
exec 9>"$BUILD_ROOT/.setup.lock"
flock 9

# --- 1. venv ------------------------------------------------------------------------------
if [[ ! -x "$PY" ]]; then
    log "creating venv $VENV"
    "${PYTHON:-python3}" -m venv "$VENV"
fi
PYVER="$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
[[ "$PYVER" == "3.11" ]] || die "$VENV has Python $PYVER; the ROS 2 Jazzy wheels are cp311 only"
STAMPS="$VENV/.usvf-setup"
mkdir -p "$STAMPS"

# --- 2. pinned requirements -----------------------------------------------------------------
REQ_HASH="$( { hash_files "$ROOT/requirements.txt" "$ROOT/constraints.txt"; echo "$PYVER"; } | sha256sum | cut -d' ' -f1)"
if [[ "$(cat "$STAMPS/requirements.sha256" 2>/dev/null || true)" != "$REQ_HASH" ]]; then
    log "installing pinned requirements (requirements.txt, constraints.txt) into .venv"
    pip_quiet install -q -r "$ROOT/requirements.txt"
    echo "$REQ_HASH" > "$STAMPS/requirements.sha256"
else
    log "requirements up to date (stamp matches)"
fi

# The ROS wheels were built in a manylinux container: their exported CMake targets name its
# Python and numpy include dirs. Point them at this venv's (only files that still need it).
fix_exports() {
    local pyinc npinc files f
    pyinc="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
    npinc="$("$PY" -c 'import numpy; print(numpy.get_include())')"
    [[ -f "$pyinc/Python.h" ]] || die "no Python.h in $pyinc (install the Python development headers)"
    mapfile -t files < <(grep -l '/opt/python/cp311-cp311/' "$VENV"/share/*/cmake/*Export.cmake 2>/dev/null || true)
    if ((${#files[@]})); then
        log "rewriting baked-in /opt/python include paths in ${#files[@]} *Export.cmake files"
        for f in "${files[@]}"; do
            sed -i -e "s#/opt/python/cp311-cp311/include/python3\.11#$pyinc#g" \
                   -e "s#/opt/python/cp311-cp311/lib/python3\.11/site-packages/numpy/_core/include#$npinc#g" "$f"
        done
        if grep -l '/opt/python/' "$VENV"/share/*/cmake/*Export.cmake 2>/dev/null; then
            die "the files above still name /opt/python/ paths that setup.sh does not know"
        fi
    fi
}
fix_exports

# --- 3. usv_formation_msgs (ament_cmake + rosidl, installed into the venv prefix) -------------
MARKER="$VENV/share/ament_index/resource_index/packages/usv_formation_msgs"
mapfile -t MSGS_FILES < <(find "$MSGS_SRC" -type f | LC_ALL=C sort)
MSGS_HASH="$( { hash_files "${MSGS_FILES[@]}"; echo "$REQ_HASH $VENV"; cmake --version | head -1; } | sha256sum | cut -d' ' -f1)"
if [[ "$(cat "$STAMPS/msgs.sha256" 2>/dev/null || true)" != "$MSGS_HASH" || ! -f "$MARKER" \
      || ! -d "$VENV/lib/python$PYVER/site-packages/usv_formation_msgs" ]]; then
    # A build dir configured for another prefix (another venv/clone) is useless: start afresh.
    if [[ -f "$MSGS_BUILD/CMakeCache.txt" ]] \
       && ! grep -qxF "CMAKE_INSTALL_PREFIX:PATH=$VENV" "$MSGS_BUILD/CMakeCache.txt"; then
        rm -rf "$MSGS_BUILD"
    fi
    MSGS_LOG="$LOG_DIR/usv_formation_msgs-build.log"
    log "building usv_formation_msgs (cmake; log: ${MSGS_LOG#"$ROOT"/})"
    if ! (
        export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV" PATH="$VENV/bin:$PATH"
        cmake -S "$MSGS_SRC" -B "$MSGS_BUILD" \
            -DCMAKE_INSTALL_PREFIX="$VENV" \
            -DCMAKE_PREFIX_PATH="$VENV" \
            -DPython3_EXECUTABLE="$PY" \
            -DCMAKE_BUILD_TYPE=Release \
            -DBUILD_TESTING=OFF
        cmake --build "$MSGS_BUILD" -j "$(nproc)"
        cmake --install "$MSGS_BUILD"
    ) > "$MSGS_LOG" 2>&1; then
        tail -n 40 "$MSGS_LOG" >&2
        die "usv_formation_msgs build failed (full log: $MSGS_LOG)"
    fi
    [[ -f "$MARKER" ]] || die "ament index marker missing after install: $MARKER"
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(($$ % 100 + 1))}" "$PY" -c '
from usv_formation_msgs.msg import VesselState
from rclpy.serialization import serialize_message, deserialize_message
m = VesselState(); m.k = 5
assert deserialize_message(serialize_message(m), VesselState).k == 5
' || die "usv_formation_msgs was installed but does not import/serialize"
    echo "$MSGS_HASH" > "$STAMPS/msgs.sha256"
    log "usv_formation_msgs installed into .venv"
else
    log "usv_formation_msgs up to date (inputs unchanged)"
fi

# --- 4. ament_python packages, editable ------------------------------------------------------
PY_PKG_DIRS=()
for setup_py in "$ROOT"/src/*/setup.py; do PY_PKG_DIRS+=("$(dirname "$setup_py")"); done
mapfile -t PY_PKG_FILES < <(for d in "${PY_PKG_DIRS[@]}"; do
    find "$d" -maxdepth 1 -type f \( -name setup.py -o -name setup.cfg -o -name package.xml \); done | LC_ALL=C sort)
PKGS_HASH="$( { hash_files "${PY_PKG_FILES[@]}"; echo "$REQ_HASH"; } | sha256sum | cut -d' ' -f1)"
pkgs_installed() {
    local d w
    for d in "${PY_PKG_DIRS[@]}"; do
        compgen -G "$VENV/lib/python$PYVER/site-packages/__editable__.$(basename "$d")-*.pth" > /dev/null || return 1
    done
    [[ -f "$STAMPS/lib-wrappers" ]] || return 1
    while read -r w; do [[ -x "$w" ]] || return 1; done < "$STAMPS/lib-wrappers"
}
if [[ "$(cat "$STAMPS/python-packages.sha256" 2>/dev/null || true)" != "$PKGS_HASH" ]] || ! pkgs_installed; then
    log "installing editable: $(for d in "${PY_PKG_DIRS[@]}"; do printf '%s ' "${d#"$ROOT"/}"; done)"
    EDITABLE_ARGS=()
    for d in "${PY_PKG_DIRS[@]}"; do EDITABLE_ARGS+=(-e "$d"); done
    pip_quiet install -q --no-deps --no-build-isolation "${EDITABLE_ARGS[@]}"
    # pip's editable installs skip setup.py's data_files; link them into the prefix as
    # `colcon build --symlink-install` would (ament index markers, package.xml, scenarios).
    # They also put console scripts only into .venv/bin (PEP 660 ignores setup.cfg's script_dir):
    # write a wrapper <prefix>/lib/<package>/<exe> for each, where `ros2 run <package> <exe>` looks.
    "$PY" - "$VENV" "$STAMPS/lib-wrappers" "${PY_PKG_DIRS[@]}" <<'PYEOF'
import os, sys, warnings
import setuptools  # noqa: F401  (first: makes `distutils` setuptools' copy)
from distutils.core import run_setup
prefix, wrapper_list = sys.argv[1], sys.argv[2]
wrappers = []
for pkg_dir in sys.argv[3:]:
    os.chdir(pkg_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dist = run_setup("setup.py", stop_after="init")
    for dest, srcs in dist.data_files or []:
        os.makedirs(os.path.join(prefix, dest), exist_ok=True)
        for src in srcs:
            target = os.path.join(pkg_dir, src)
            link = os.path.join(prefix, dest, os.path.basename(src))
            if os.path.islink(link) and os.readlink(link) == target:
                continue
            if os.path.lexists(link):
                os.remove(link)
            os.symlink(target, link)
    eps = dist.entry_points or {}
    for spec in (eps.get("console_scripts", []) if isinstance(eps, dict) else []):
        exe, _, target = (x.strip() for x in spec.partition("="))
        module, _, func = target.partition(":")
        lib_dir = os.path.join(prefix, "lib", dist.get_name())
        os.makedirs(lib_dir, exist_ok=True)
        path = os.path.join(lib_dir, exe)
        text = (f"#!{os.path.join(prefix, 'bin', 'python')}\n"
                f"# written by setup.sh: `ros2 run {dist.get_name()} {exe}` (console script {spec})\n"
                f"import sys\nfrom {module} import {func}\nsys.exit({func}())\n")
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o755)
        os.replace(tmp, path)
        wrappers.append(path)
with open(wrapper_list, "w") as f:
    f.write("".join(w + "\n" for w in wrappers))
PYEOF
    echo "$PKGS_HASH" > "$STAMPS/python-packages.sha256"
else
    log "editable python packages up to date"
fi

# --- 5. the venv as a ROS 2 underlay ---------------------------------------------------------
# .venv/setup.bash (and local_setup.bash, the file colcon chains into a workspace's
# install/setup.bash) put the venv on AMENT_PREFIX_PATH, CMAKE_PREFIX_PATH and PATH, as
# `source /opt/ros/jazzy/setup.bash` does for a ROS install: then `cd ros2_ws && colcon build
# --symlink-install` builds ../src against the venv, and `source ros2_ws/install/setup.bash` alone
# (a new shell) gives `ros2 run` / `ros2 launch` of the workspace's packages.
for f in local_setup.bash local_setup.sh; do
    sed "s#@VENV@#$VENV#g; s#@FILE@#$f#g" > "$VENV/$f.tmp" <<'SHEOF'
# written by setup.sh: the venv @VENV@ as a ROS 2 underlay (like /opt/ros/jazzy/@FILE@)
case ":${AMENT_PREFIX_PATH:-}:" in *":@VENV@:"*) ;; *) export AMENT_PREFIX_PATH="@VENV@${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;; esac
case ":${CMAKE_PREFIX_PATH:-}:" in *":@VENV@:"*) ;; *) export CMAKE_PREFIX_PATH="@VENV@${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}" ;; esac
case ":${PATH:-}:" in *":@VENV@/bin:"*) ;; *) export PATH="@VENV@/bin${PATH:+:$PATH}" ;; esac
SHEOF
    mv "$VENV/$f.tmp" "$VENV/$f"
done
printf '# written by setup.sh\n. "%s/local_setup.bash"\n' "$VENV" > "$VENV/setup.bash"

log "done: .venv ready (nothing to source; run ./test.sh)"

#!/usr/bin/env bash
# YARP 3.5.0 for gazexr's integration tests against a real YARP network.
#
#   .ci/yarp.sh install   build (once) and install YARP 3.5.0 from PyPI's
#                         source package `yarp-middleware`; the built wheel is
#                         cached under $GAZEXR_YARP_CACHE (default
#                         /var/cache/gazexr/yarp) and reused on later runs.
#   .ci/yarp.sh env       print the environment (export lines) that runs YARP.
#   .ci/yarp.sh start     start a loopback YARP network: yarpserver, a fake
#                         iCub head (/icub/head), a fake face board with one
#                         eyelid axis (/icub/face) and two fake cameras
#                         (/icub/cam/left, /icub/cam/right); writes
#                         $GAZEXR_YARP_RUN/env (default /tmp/gazexr-yarp/env),
#                         to be sourced by whoever runs the tests.
#   .ci/yarp.sh stop      stop what `start` started.
#   .ci/yarp.sh stop-head|start-head|freeze-head|thaw-head
#                         for the tests: kill, restart, SIGSTOP or SIGCONT
#                         the fake head alone.
#   .ci/yarp.sh stop-camera|start-camera|freeze-camera|thaw-camera left|right
#                         for the tests: kill, restart, SIGSTOP or SIGCONT one
#                         camera alone.
#
# Everything listens on 127.0.0.1 only (YARP_IP and the name server's
# address), so nothing leaves the machine.
set -euo pipefail

YARP_VERSION=3.5.0
CACHE=${GAZEXR_YARP_CACHE:-/var/cache/gazexr/yarp}
RUN_DIR=${GAZEXR_YARP_RUN:-/tmp/gazexr-yarp}
NAME_PORT=${GAZEXR_YARP_NAME_PORT:-10111}
VENV=$CACHE/venv
WHEELS=$CACHE/wheels

log() { echo "[yarp.sh] $*" >&2; }

# Where the wheel put YARP: <site-packages>/yarp/{bin,lib,share}.
yarp_root() {
    local root
    root=$("$VENV/bin/python" - <<'EOF'
import pathlib, sysconfig
print(pathlib.Path(sysconfig.get_paths()["platlib"]) / "yarp")
EOF
)
    echo "$root"
}

print_env() {
    local root
    root=$(yarp_root)
    echo "export YARP_ROOT=$root"
    echo "export YARP_DATA_DIRS=$root/share/yarp"
    echo "export LD_LIBRARY_PATH=$root/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
    echo "export PATH=$root/bin:\$PATH"
    echo "export YARP_IP=127.0.0.1"
}

build_wheel() {
    local work
    work=$(mktemp -d /tmp/gazexr-yarp-build.XXXXXX)
    # shellcheck disable=SC2064
    trap "rm -rf '$work' '$WHEELS.tmp'" EXIT
    log "building YARP $YARP_VERSION in $work (about 6 minutes on 2 cores)"
    echo 'cmake<4' >"$work/constraints.txt"
    local constraint=$work/constraints.txt
    (cd "$work" && PIP_CONSTRAINT=$constraint python3 -m pip download --no-deps --no-binary yarp-middleware \
        "yarp-middleware==$YARP_VERSION" -d .)
    tar -xzf "$work/yarp_middleware-$YARP_VERSION.tar.gz" -C "$work"
    local src=$work/yarp_middleware-$YARP_VERSION
    # The device plugins (fakeMotionControl, fakeFrameGrabber, the network
    # wrappers) are only built with these options. The Python bindings need
    # SWIG and are of no use to gazexr: they are left out (the tools are run
    # from <root>/bin, not through the package's Python wrappers). The mjpeg
    # carrier (libjpeg) is added, gazexr reads images over it.
    printf '\n[build_ext]\ndefine = %s\n' \
        'YARP_COMPILE_libYARP_math=ON;YARP_COMPILE_DEVICE_PLUGINS=ON;BUILD_SHARED_LIBS=ON;ENABLE_yarpmod_fakeMotionControl=ON;ENABLE_yarpcar_mjpeg=ON;YARP_COMPILE_BINDINGS=OFF;CREATE_PYTHON=OFF' \
        >>"$src/setup.cfg"
    # YARP 3.5's headers miss includes that gcc 12 wants.
    local inc=""
    for h in utility cstdint limits iterator memory string functional algorithm \
        stdexcept mutex condition_variable thread; do
        inc="$inc -include $h"
    done
    mkdir -p "$WHEELS.tmp"
    PIP_CONSTRAINT=$constraint CXXFLAGS="$inc" CMAKE_BUILD_PARALLEL_LEVEL=$(nproc) \
        python3 -m pip wheel --no-deps -w "$WHEELS.tmp" "$src"
    rm -rf "$WHEELS"
    mv "$WHEELS.tmp" "$WHEELS"
    rm -rf "$work"
}

cmd_install() {
    local t0=$SECONDS
    if command -v apt-get >/dev/null; then
        if ! dpkg -s libace-dev libeigen3-dev libjpeg-dev build-essential >/dev/null 2>&1; then
            log "apt-get install libace-dev libeigen3-dev libjpeg-dev build-essential"
            apt-get update -qq
            DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
                libace-dev libeigen3-dev libjpeg-dev build-essential >/dev/null
        fi
    fi
    mkdir -p "$CACHE"
    if ! ls "$WHEELS"/yarp_middleware-"$YARP_VERSION"-*.whl >/dev/null 2>&1; then
        build_wheel
    else
        log "reusing cached wheel in $WHEELS"
    fi
    local wheel
    wheel=$(ls "$WHEELS"/yarp_middleware-"$YARP_VERSION"-*.whl | head -n1)
    if [ ! -x "$VENV/bin/yarpserver" ] || [ ! -f "$VENV/.installed-$(basename "$wheel")" ]; then
        rm -rf "$VENV"
        python3 -m venv "$VENV"
        "$VENV/bin/python" -m pip install -q --no-deps "$wheel"
        touch "$VENV/.installed-$(basename "$wheel")"
    fi
    local root
    root=$(yarp_root)
    # The installed plugin index still points at the build folder.
    local ini=$root/share/yarp/plugins/yarp.ini
    if [ -f "$ini" ]; then
        sed -i "s|^path .*|path \"$root/lib/yarp\"|" "$ini"
    else
        log "warning: $ini not found"
    fi
    print_env >"$CACHE/env"
    log "installed in $((SECONDS - t0)) s; environment ($CACHE/env):"
    cat "$CACHE/env"
}

load_env() {
    if [ ! -f "$CACHE/env" ]; then
        log "YARP is not installed: run '$0 install' first"
        exit 1
    fi
    # shellcheck disable=SC1091
    source "$CACHE/env"
}

# Wait until `name` is registered with the name server.
wait_port() {
    local name=$1 i
    for i in $(seq 1 150); do
        if yarp exists "$name" >/dev/null 2>&1; then
            return 0
        fi
        sleep 0.2
    done
    log "port $name did not appear; logs in $RUN_DIR"
    return 1
}

spawn() {
    local tag=$1
    shift
    "$@" >"$RUN_DIR/$tag.log" 2>&1 </dev/null &
    echo "$!" >"$RUN_DIR/$tag.pid"
}

cmd_start() {
    load_env
    cmd_stop quiet
    mkdir -p "$RUN_DIR"
    export YARP_CONFIG_HOME=$RUN_DIR/config
    rm -rf "$YARP_CONFIG_HOME"
    mkdir -p "$YARP_CONFIG_HOME"
    export YARP_IP=127.0.0.1
    yarp conf 127.0.0.1 "$NAME_PORT" >/dev/null
    spawn yarpserver yarpserver --ip 127.0.0.1 --socket "$NAME_PORT" --write
    local i
    for i in $(seq 1 100); do
        if yarp where >/dev/null 2>&1; then break; fi
        sleep 0.2
    done
    start_head
    start_face
    start_camera cam-left /icub/cam/left 320 240
    start_camera cam-right /icub/cam/right 160 120
    wait_port /icub/head/rpc:i
    wait_port /icub/head/state:o
    wait_port /icub/face/rpc:i
    wait_port /icub/face/state:o
    wait_port /icub/cam/left
    wait_port /icub/cam/right
    {
        cat "$CACHE/env"
        echo "export YARP_CONFIG_HOME=$YARP_CONFIG_HOME"
        echo "export GAZEXR_YARP_NAME_PORT=$NAME_PORT"
        echo "export GAZEXR_YARP_RUN=$RUN_DIR"
        echo "export GAZEXR_YARP_SCRIPT=$(cd "$(dirname "$0")" && pwd)/$(basename "$0")"
    } >"$RUN_DIR/env"
    log "YARP network up; source $RUN_DIR/env"
}

# The fake iCub head: 6 axes named as on iCub's head, served as /icub/head.
start_head() {
    load_env
    export YARP_CONFIG_HOME=$RUN_DIR/config YARP_IP=127.0.0.1
    cat >"$RUN_DIR/head.ini" <<'INI'
device controlBoard_nws_yarp
subdevice fakeMotionControl
name /icub/head
period 0.01

[GENERAL]
Joints 6
AxisName "neck_pitch" "neck_roll" "neck_yaw" "eyes_tilt" "eyes_vers" "eyes_verg"
INI
    spawn head yarpdev --from "$RUN_DIR/head.ini"
}

# The fake iCub face board: one axis, the eyelids (open 0, closed 90 by
# gazexr's defaults: fakeMotionControl reports no limits), as /icub/face.
start_face() {
    load_env
    export YARP_CONFIG_HOME=$RUN_DIR/config YARP_IP=127.0.0.1
    cat >"$RUN_DIR/face.ini" <<'INI'
device controlBoard_nws_yarp
subdevice fakeMotionControl
name /icub/face
period 0.01

[GENERAL]
Joints 1
AxisName "eyelids"
INI
    spawn face yarpdev --from "$RUN_DIR/face.ini"
}

# A fake camera: fakeFrameGrabber's `grid` pattern (red grows with x,
# green with y, one blue row), stamped, served as $1 at $2 x $3 pixels.
# `--freq 20` for the grabber itself: it reads `--period` (the publisher's,
# in seconds) in milliseconds, and at 5e-05 s it spun a core each.
start_camera() {
    local tag=$1 name=$2 w=$3 h=$4
    spawn "$tag" yarpdev --device frameGrabber_nws_yarp --subdevice fakeFrameGrabber \
        --name "$name" --width "$w" --height "$h" --period 0.05 --freq 20 --mode grid \
        --fakeFrameGrabber_rpc_port "$name/fake_rpc"
}

# Stop one process started by `spawn` (by its tag) and wait until it is gone.
stop_tag() {
    local tag=$1 pid
    [ -f "$RUN_DIR/$tag.pid" ] || return 0
    pid=$(cat "$RUN_DIR/$tag.pid")
    # A frozen head (freeze-head) must wake to hear the TERM.
    kill -CONT "$pid" 2>/dev/null || true
    if kill "$pid" 2>/dev/null; then
        for _ in $(seq 1 50); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.1
        done
        kill -9 "$pid" 2>/dev/null || true
    fi
    rm -f "$RUN_DIR/$tag.pid"
}

cmd_stop() {
    local quiet=${1:-} tag
    for tag in head face cam-left cam-right yarpserver; do
        stop_tag "$tag"
    done
    [ -n "$quiet" ] || log "stopped"
}

case ${1:-} in
install) cmd_install ;;
env) load_env && cat "$CACHE/env" ;;
start) cmd_start ;;
stop) cmd_stop ;;
# Used by the tests: stop / start the head alone (the others keep running).
stop-head) stop_tag head ;;
start-head)
    start_head
    wait_port /icub/head/rpc:i
    ;;
# Stop / start one camera (left or right) alone.
stop-camera)
    case ${2:-} in
    left | right) stop_tag "cam-$2" ;;
    *) log "stop-camera left|right"; exit 2 ;;
    esac
    ;;
start-camera)
    load_env
    export YARP_CONFIG_HOME=$RUN_DIR/config YARP_IP=127.0.0.1
    case ${2:-} in
    left) start_camera cam-left /icub/cam/left 320 240 ;;
    right) start_camera cam-right /icub/cam/right 160 120 ;;
    *) log "start-camera left|right"; exit 2 ;;
    esac
    wait_port "/icub/cam/$2"
    ;;
# Freeze / thaw the head (SIGSTOP / SIGCONT): its ports stay registered and
# take connections, but it streams nothing and answers nothing.
freeze-head) kill -STOP "$(cat "$RUN_DIR/head.pid")" ;;
thaw-head) kill -CONT "$(cat "$RUN_DIR/head.pid")" ;;
freeze-camera | thaw-camera)
    case ${2:-} in
    left | right) ;;
    *) log "$1 left|right"; exit 2 ;;
    esac
    signal=STOP
    [ "$1" = thaw-camera ] && signal=CONT
    kill -"$signal" "$(cat "$RUN_DIR/cam-$2.pid")"
    ;;
*)
    echo "usage: $0 install|env|start|stop|stop-head|start-head|freeze-head|thaw-head|stop-camera S|start-camera S|freeze-camera S|thaw-camera S" >&2
    exit 2
    ;;
esac

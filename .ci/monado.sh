#!/usr/bin/env bash
# Monado (Debian trixie) as a headless OpenXR runtime for gazexr's headset tests.
#
# Usage (as root):
#   .ci/monado.sh setup            build or reuse the cached trixie root, mount what it needs
#   .ci/monado.sh start [--controllers KIND]
#                                  start monado-service in the root (background), wait until ready;
#                                  KIND (simple, wmr, ml2): the simulated driver's two controllers
#   .ci/monado.sh stop             stop it
#   .ci/monado.sh status           print "running PID" or "stopped"; exit 0 when running
#   .ci/monado.sh exec [--bind DIR]... [--env K=V]... -- PROG [ARGS...]
#                                  run a host-built PROG inside the root; PROG's folder and each
#                                  --bind DIR are bind-mounted at the same path, so paths in ARGS
#                                  work unchanged; the OpenXR loader finds Monado as the runtime
#   .ci/monado.sh teardown         stop the service and unmount everything (the cache stays)
#   .ci/monado.sh root             print the root's path
#
# Environment:
#   GAZEXR_TRIXIE_ROOT  the root (default /var/cache/gazexr/trixie-root)
#   GAZEXR_MONADO_LOG   the service's log (default /tmp/gazexr-monado/monado-service.log)
#   GAZEXR_MONADO_CONTROLLERS  as --controllers (default none: the HMD alone)
#   DEBIAN_MIRROR       the trixie mirror (default: the Debian mirror the host's apt uses)
#
# The service runs with the null compositor (20 Hz, 320x240 views, renders nothing) and the
# simulated HMD, with stdin on /dev/null; IPC_EXIT_ON_DISCONNECT=1 makes it exit when its
# client disconnects, so start it before each client run.
set -euo pipefail

ROOT="${GAZEXR_TRIXIE_ROOT:-/var/cache/gazexr/trixie-root}"
STATE_DIR="/tmp/gazexr-monado"
LOG="${GAZEXR_MONADO_LOG:-$STATE_DIR/monado-service.log}"
PIDFILE="$STATE_DIR/monado-service.pid"
# The host's own Debian mirror (deb822 sources first, then the one-line format).
host_mirror() {
    local uri
    uri=$(grep -hs '^URIs:' /etc/apt/sources.list.d/*.sources | awk '{print $2}' | grep -v security | head -n 1)
    [ -n "$uri" ] || uri=$(grep -hs '^deb ' /etc/apt/sources.list | awk '{print $2}' | grep -v security | head -n 1)
    echo "$uri"
}
MIRROR="${DEBIAN_MIRROR:-$(host_mirror)}"
PACKAGES=(monado-service libopenxr1-monado libopenxr-loader1 mesa-vulkan-drivers
    openxr-layer-apidump openxr-layer-corevalidation)
# The stamp records what the cached root holds; a different package list rebuilds it.
STAMP_TEXT="gazexr trixie root v1: ${PACKAGES[*]}"
STAMP="$ROOT/.gazexr-root-ready"
# Where Monado's IPC socket appears inside the root (XDG_RUNTIME_DIR is set to /run/gazexr).
RUNTIME_DIR=/run/gazexr
SOCKET="$RUNTIME_DIR/monado_comp_ipc"

log() { echo "monado.sh: $*" >&2; }
die() { log "error: $*"; exit 1; }

need_root() { [ "$(id -u)" = 0 ] || die "must run as root (debootstrap, chroot and mount need it)"; }

is_mounted() { mountpoint -q "$1"; }

mount_root() {
    [ -f "$STAMP" ] || die "no root at $ROOT: run '$0 setup' first"
    is_mounted "$ROOT/proc" || mount -t proc proc "$ROOT/proc"
    is_mounted "$ROOT/sys" || mount --rbind /sys "$ROOT/sys"
    is_mounted "$ROOT/dev" || mount --rbind /dev "$ROOT/dev"
    mkdir -p "$ROOT/dev/shm"
    # A fresh /tmp and /run of the root's own, so no stale socket survives a reboot or a cache.
    is_mounted "$ROOT/tmp" || mount -t tmpfs -o mode=1777 tmpfs "$ROOT/tmp"
    is_mounted "$ROOT/run" || mount -t tmpfs -o mode=755 tmpfs "$ROOT/run"
    mkdir -p "$ROOT$RUNTIME_DIR"
    chmod 700 "$ROOT$RUNTIME_DIR"
    # Name resolution for apt inside the root.
    cp -L /etc/resolv.conf "$ROOT/etc/resolv.conf" 2>/dev/null || true
}

unmount_root() { unmount_root_at "$ROOT"; }

in_root() {
    chroot "$ROOT" /usr/bin/env -i PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
        HOME=/root LANG=C.UTF-8 DEBIAN_FRONTEND=noninteractive "$@"
}

cmd_setup() {
    need_root
    if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$STAMP_TEXT" ]; then
        log "reusing cached root $ROOT"
        mount_root
        return 0
    fi
    local t0 build
    t0=$(date +%s)
    if ! command -v debootstrap >/dev/null; then
        log "installing debootstrap on the host"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends debootstrap >/dev/null
    fi
    # Build beside the final place and move it in only when complete, so an interrupted
    # set-up never leaves a half root that looks cached.
    build="$ROOT.build"
    unmount_root_at "$build"
    rm -rf "$build"
    if [ -d "$ROOT" ]; then
        unmount_root
        rm -rf "$ROOT"
    fi
    mkdir -p "$(dirname "$ROOT")"
    log "debootstrap --variant=minbase trixie $build ($MIRROR)"
    debootstrap --variant=minbase trixie "$build" "$MIRROR" >"$build.debootstrap.log" 2>&1 ||
        { tail -n 30 "$build.debootstrap.log" >&2; die "debootstrap failed (log: $build.debootstrap.log)"; }
    rm -f "$build.debootstrap.log"
    mv "$build" "$ROOT"
    echo "building" >"$STAMP"
    # mount_root wants the stamp; write the real one only after the packages are in.
    mount_root
    log "installing ${PACKAGES[*]}"
    in_root apt-get update -qq
    in_root apt-get install -y -qq --no-install-recommends "${PACKAGES[@]}" >/dev/null ||
        die "apt-get install in the root failed"
    in_root apt-get clean
    echo "$STAMP_TEXT" >"$STAMP"
    log "root ready at $ROOT in $(($(date +%s) - t0)) s ($(du -sh -x "$ROOT" 2>/dev/null | cut -f1))"
}

unmount_root_at() {
    local dir="$1" m
    [ -d "$dir" ] || return 0
    for m in $(awk -v r="$dir" '$5 == r || index($5, r "/") == 1 { print $5 }' /proc/self/mountinfo | sort -r); do
        umount -l "$m" 2>/dev/null || true
    done
}

service_pid() {
    local pid
    [ -f "$PIDFILE" ] || return 1
    pid=$(cat "$PIDFILE")
    [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null || return 1
    echo "$pid"
}

cmd_start() {
    local kind="${GAZEXR_MONADO_CONTROLLERS:-}"
    if [ "${1:-}" = "--controllers" ]; then
        kind="${2:-}"
        case "$kind" in simple|wmr|ml2) ;; *) die "start --controllers: simple, wmr or ml2, not '$kind'" ;; esac
    fi
    need_root
    mount_root
    if pid=$(service_pid); then
        log "monado-service already running (pid $pid)"
        return 0
    fi
    mkdir -p "$STATE_DIR" "$(dirname "$LOG")"
    rm -f "$ROOT$SOCKET"
    # setsid: its own process group, so stop can end the service and nothing else.
    # The simulated driver's two controllers, of that kind; none: the HMD alone.
    local controllers=()
    if [ -n "$kind" ]; then
        controllers=(SIMULATED_LEFT="$kind" SIMULATED_RIGHT="$kind")
    fi
    setsid chroot "$ROOT" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root \
        XDG_RUNTIME_DIR="$RUNTIME_DIR" XRT_COMPOSITOR_NULL=1 SIMULATED_ENABLE=1 XRT_NO_STDIN=1 \
        IPC_EXIT_ON_DISCONNECT=1 "${controllers[@]}" monado-service </dev/null >"$LOG" 2>&1 &
    echo $! >"$PIDFILE"
    local i
    for i in $(seq 1 200); do
        if [ -S "$ROOT$SOCKET" ]; then
            log "monado-service ready (pid $(cat "$PIDFILE"), log $LOG)"
            return 0
        fi
        if ! service_pid >/dev/null; then
            tail -n 30 "$LOG" >&2 || true
            die "monado-service exited during start (log: $LOG)"
        fi
        sleep 0.1
    done
    tail -n 30 "$LOG" >&2 || true
    die "monado-service not ready after 20 s (no socket $SOCKET in the root; log: $LOG)"
}

cmd_stop() {
    local pid i
    if ! pid=$(service_pid); then
        log "monado-service not running"
        rm -f "$PIDFILE"
        return 0
    fi
    kill -TERM -- "-$pid" 2>/dev/null || kill -TERM "$pid" 2>/dev/null || true
    for i in $(seq 1 50); do
        kill -0 "$pid" 2>/dev/null || break
        sleep 0.1
    done
    if kill -0 "$pid" 2>/dev/null; then
        log "monado-service (pid $pid) ignored SIGTERM; sending SIGKILL"
        kill -KILL -- "-$pid" 2>/dev/null || kill -KILL "$pid" 2>/dev/null || true
    fi
    rm -f "$PIDFILE" "$ROOT$SOCKET"
    log "monado-service stopped"
}

cmd_status() {
    if pid=$(service_pid); then echo "running $pid"; else echo "stopped"; return 1; fi
}

cmd_exec() {
    need_root
    mount_root
    local binds=() envs=()
    while [ $# -gt 0 ]; do
        case "$1" in
        --bind) binds+=("$(realpath "$2")"); shift 2 ;;
        --env) envs+=("$2"); shift 2 ;;
        --) shift; break ;;
        *) break ;;
        esac
    done
    [ $# -gt 0 ] || die "exec: no program given"
    local prog
    prog=$(realpath "$1") || die "exec: no program $1"
    shift
    [ -x "$prog" ] || die "exec: $prog is not executable"
    binds+=("$(dirname "$prog")")
    local d made=()
    for d in "${binds[@]}"; do
        [ -d "$d" ] || die "exec: --bind $d is not a folder"
        if [ -d "$ROOT$d" ] && ! is_mounted "$ROOT$d" &&
            [ -n "$(find "$ROOT$d" -xdev -not -type d -print -quit)" ]; then
            die "exec: binding $d would hide the root's own $d (use a folder outside the system's)"
        fi
        mkdir -p "$ROOT$d"
        if ! is_mounted "$ROOT$d"; then
            mount --bind "$d" "$ROOT$d"
            made+=("$ROOT$d")
        fi
    done
    local rc=0
    in_root XDG_RUNTIME_DIR="$RUNTIME_DIR" RUST_BACKTRACE="${RUST_BACKTRACE:-1}" \
        ${RUST_LOG:+RUST_LOG="$RUST_LOG"} "${envs[@]}" "$prog" "$@" || rc=$?
    # Undo this call's binds (deepest first), so the cached root holds no stale mounts.
    local i
    for ((i = ${#made[@]} - 1; i >= 0; i--)); do
        umount "${made[$i]}" 2>/dev/null || umount -l "${made[$i]}" 2>/dev/null || true
    done
    return "$rc"
}

case "${1:-}" in
setup) cmd_setup ;;
start) shift; cmd_start "$@" ;;
stop) cmd_stop ;;
status) cmd_status ;;
exec) shift; cmd_exec "$@" ;;
teardown) cmd_stop; unmount_root ;;
root) echo "$ROOT" ;;
*) sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; exit 2 ;;
esac

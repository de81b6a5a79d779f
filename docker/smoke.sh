#!/usr/bin/env bash
# The compose stack, for real, under podman: build the image (on a base made with
# debootstrap when there is no registry), bring docker-compose.yml up, upload the
# workspace, set a goal over HTTP and wait for arrival; then restart the server, and
# re-create its container, and check each time that the run is still in the store on
# the /data volume. With --netem, bring the server up with docker-compose.netem.yml too
# and check that it gets as far as tc (on a kernel without netem: tc's refusal).
#
#   docker/smoke.sh [--netem] [--keep]
#
# --keep leaves the work directory (build and compose logs) in place. Environment:
#   ISPACE_BASE      the image to build on (default localhost/ispace-base:bookworm, made
#                    with debootstrap and podman import when missing: needs root or sudo)
#   ISPACE_IMAGE     the image to build and run (default localhost/ispace-nav:smoke)
#   CONTAINERS_CONF  podman's settings (default docker/containers.conf: runc, cgroupfs,
#                    explicit nofile/nproc limits)
#   ISPACE_BUILD_CA  a CA bundle the build's pip trusts (default the host's,
#                    /etc/ssl/certs/ca-certificates.crt, for a TLS-inspecting proxy; empty:
#                    none). It is mounted for the build only, never copied into the image.
#   SMOKE_WAIT_S     how long each wait may take (default 240 s)
# It exits 0 when every check passed, else 1 with the reason; the stack, its network and
# its volume are removed on exit either way.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
netem=0
keep=0
for arg in "$@"; do
    case "$arg" in
        --netem) netem=1 ;;
        --keep) keep=1 ;;
        -h | --help)
            sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'
            exit 0
            ;;
        *)
            echo "smoke: unknown argument $arg (usage: docker/smoke.sh [--netem] [--keep])" >&2
            exit 2
            ;;
    esac
done

DEFAULT_BASE=localhost/ispace-base:bookworm
export ISPACE_BASE="${ISPACE_BASE:-$DEFAULT_BASE}"
export ISPACE_IMAGE="${ISPACE_IMAGE:-localhost/ispace-nav:smoke}"
export CONTAINERS_CONF="${CONTAINERS_CONF:-$repo/docker/containers.conf}"
ca="${ISPACE_BUILD_CA-/etc/ssl/certs/ca-certificates.crt}"
wait_s="${SMOKE_WAIT_S:-240}"
project="ispace-smoke-$$"
work=$(mktemp -d "${TMPDIR:-/tmp}/ispace-smoke.XXXXXX")
status=1 # what the EXIT trap reports: set to 0 only once every check has passed
started=$(date -u '+%Y-%m-%d %H:%M:%S UTC')

say() { printf '[%4ds] %s\n' "$SECONDS" "$*"; }
fail() {
    printf '[%4ds] smoke: FAILED: %s\n' "$SECONDS" "$*" >&2
    exit 1
}
need() { command -v "$1" > /dev/null || fail "$1 is not installed ($2)"; }
as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

compose_files=(-f docker-compose.yml)
compose() { podman-compose -p "$project" "${compose_files[@]}" "$@" >> "$work/compose.log" 2>&1; }

cleanup() {
    local rc=$?
    [ "$status" -eq 0 ] || rc=1
    local names
    names=$(podman ps -a --filter "label=io.podman.compose.project=$project" \
        --format '{{.Names}}' 2> /dev/null || true)
    if [ "$rc" -ne 0 ]; then
        for name in $names; do
            podman logs "$name" > "$work/$name.log" 2>&1 || true
            echo "--- the last lines of $name's log ($work/$name.log):" >&2
            tail -n 15 "$work/$name.log" | sed 's/^/    /' >&2
        done
        [ -s "$work/compose.log" ] && echo "--- podman-compose's log: $work/compose.log" >&2
    fi
    for name in $names; do podman rm -f -t 2 "$name" > /dev/null 2>&1 || true; done
    podman volume rm -f "${project}_runs" > /dev/null 2>&1 || true
    podman network rm -f "${project}_default" > /dev/null 2>&1 || true
    if [ "$keep" -eq 1 ] || { [ "$rc" -ne 0 ] && [ -n "$(ls -A "$work")" ]; }; then
        echo "smoke: logs kept in $work" >&2
    else
        rm -rf "$work"
    fi
    if [ "$rc" -eq 0 ]; then
        say "smoke: PASSED (started $started, ${SECONDS} s in all)"
    else
        say "smoke: FAILED (started $started, ${SECONDS} s in all)" >&2
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'fail "interrupted"' INT TERM

need podman "apt-get install podman"
need podman-compose "apt-get install podman-compose"
need curl "apt-get install curl"
need python3 "apt-get install python3"
[ -f "$CONTAINERS_CONF" ] || fail "CONTAINERS_CONF=$CONTAINERS_CONF: no such file"

# --- HTTP, on the server's published port ---------------------------------------------
code=""
http_max_s=30 # a goal is planned before its answer: longer under load (http_max_s=...)
http() { # METHOD PATH [curl arguments]: sets $code, the body is in $work/body
    local method=$1 path=$2
    shift 2
    code=$(curl -sS -o "$work/body" -w '%{http_code}' --max-time "$http_max_s" -X "$method" \
        -H "Authorization: Bearer $ISPACE_TOKEN" "$@" \
        "http://127.0.0.1:$ISPACE_PORT$path" 2> "$work/curl.err") || code=000
    if [ "$code" = 000 ]; then cp "$work/curl.err" "$work/body"; fi
}
json() { # EXPR over the last body, d: e.g. json 'd["state"]'
    python3 -c 'import json, sys; d = json.load(open(sys.argv[1])); print(eval(sys.argv[2]))' \
        "$work/body" "$1"
}
# Each wait polls CHECK (a function) once a second, up to $wait_s.
wait_for() { # WHAT CHECK
    local what=$1 check=$2 until=$((SECONDS + wait_s))
    until "$check"; do
        [ "$SECONDS" -lt "$until" ] || fail "$what: not within ${wait_s} s"
        sleep 1
    done
}
running() { [ "$(podman inspect -f '{{.State.Running}}' "$1" 2> /dev/null)" = true ]; }
# The compose file's own health checks: podman has no systemd here to time them, so
# they are run on demand. A container that stopped fails at once.
healthy() { # CONTAINER
    running "$1" || fail "$1 stopped (exit status $(podman inspect -f '{{.State.ExitCode}}' "$1" 2> /dev/null))"
    podman healthcheck run "$1" > /dev/null 2>&1
}
server="${project}_server_1"
server_healthy() { healthy "$server"; }
ugv_healthy() { healthy "${project}_ugv_1"; }

# --- 1. the base image ------------------------------------------------------------------
t0=$SECONDS
if podman image exists "$ISPACE_BASE"; then
    say "base    $ISPACE_BASE exists: reused"
elif [ "$ISPACE_BASE" = "$DEFAULT_BASE" ]; then
    need debootstrap "apt-get install debootstrap"
    say "base    $ISPACE_BASE missing: debootstrap bookworm (minbase, python3) ..."
    as_root debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
        bookworm "$work/rootfs" > "$work/debootstrap.log" 2>&1 \
        || fail "debootstrap failed, see $work/debootstrap.log"
    as_root tar -C "$work/rootfs" -c . | podman import -q - "$ISPACE_BASE" > /dev/null \
        || fail "podman import of the debootstrap tree failed"
    as_root rm -rf "$work/rootfs"
    say "base    $ISPACE_BASE made in $((SECONDS - t0)) s"
else
    say "base    $ISPACE_BASE: pulled by the build"
fi

# --- 2. the image -----------------------------------------------------------------------
t0=$SECONDS
build_args=(--build-arg "BASE=$ISPACE_BASE" -t "$ISPACE_IMAGE")
if [ -n "$ca" ] && [ -f "$ca" ]; then
    build_args+=(-v "$ca:/etc/ssl/certs/ca-certificates.crt:ro")
fi
say "build   $ISPACE_IMAGE from $ISPACE_BASE ..."
podman build "${build_args[@]}" . > "$work/build.log" 2>&1 \
    || { tail -n 25 "$work/build.log" >&2; fail "the image did not build (log: $work/build.log)"; }
say "build   done in $((SECONDS - t0)) s ($(podman image inspect -f '{{.Size}}' "$ISPACE_IMAGE" \
    | awk '{printf "%.0f MB", $1 / 1e6}'))"

# --- 3. the stack -----------------------------------------------------------------------
ISPACE_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))')
ISPACE_PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
export ISPACE_TOKEN ISPACE_PORT
t0=$SECONDS
compose up -d || fail "podman-compose up failed (log: $work/compose.log)"
say "up      project $project: server, ugv, camera (server on 127.0.0.1:$ISPACE_PORT)"
wait_for "the server's health check" server_healthy
say "up      server healthy after $((SECONDS - t0)) s"

podman run --rm --network none --user root -v "$work:/out" "$ISPACE_IMAGE" \
    ispace camera --scene several-boxes --save-frame /out/workspace.png > /dev/null \
    || fail "ispace camera --save-frame failed in the image"
http PUT /api/workspace -H "Content-Type: image/png" --data-binary "@$work/workspace.png"
[ "$code" = 200 ] || fail "PUT /api/workspace: HTTP $code $(cat "$work/body")"
say "upload  the empty workspace of several-boxes: $(json '"%dx%d px, %.1f %% obstacles" % (d["width_px"], d["height_px"], 100 * d["obstacle_fraction"])' 2> /dev/null || cat "$work/body")"

ugv_seen() {
    http GET /api/ugvs/ugv1
    [ "$code" = 200 ] && [ "$(json 'd["pose"] is not None and d["synced"]')" = True ]
}
wait_for "the UGV's health check" ugv_healthy
wait_for "the camera to see ugv1 and ugv1 to sync its clock" ugv_seen
say "ready   ugv1 seen at $(json '"(%.2f, %.2f)" % (d["pose"]["x"], d["pose"]["y"])'), clock synced, after $((SECONDS - t0)) s"

# --- 4. a goal, over HTTP, to arrival ---------------------------------------------------
http_max_s=180 http POST /api/ugvs/ugv1/goal -H "Content-Type: application/json" \
    --data '{"x": 3.7, "y": 2.0}'
[ "$code" = 202 ] || fail "POST /api/ugvs/ugv1/goal: HTTP $code $(cat "$work/body")"
run_id=$(json 'd["run_id"]')
say "goal    (3.70, 2.00) m: run $run_id, path $(json '"%.2f" % d["path_length_m"]') m"
t0=$SECONDS
last_print=-10
arrived() {
    http GET /api/ugvs/ugv1
    [ "$code" = 200 ] || return 1
    local state
    state=$(json 'd["state"]')
    case "$state" in
        arrived) return 0 ;;
        unreachable | idle) fail "ugv1 ended as $state: $(json 'd["error"]')" ;;
    esac
    if [ $((SECONDS - last_print)) -ge 5 ]; then
        last_print=$SECONDS
        say "        $state, $(json '"%.2f" % d["distance_to_goal_m"] if d["distance_to_goal_m"] is not None else "?"') m to go$(json '" (%s)" % d["error"] if d["error"] else ""')"
    fi
    return 1
}
wait_for "ugv1 to arrive" arrived
say "arrived after $((SECONDS - t0)) s, $(json '"%.3f m from the goal; %d poses refused, %d commands rejected" % (d["distance_to_goal_m"], d.get("poses_refused", 0), d["commands_rejected"])')"

# --- 5. the run outlives the server's container ----------------------------------------
stored() { # the run is in GET /api/runs, arrived, with its samples: its row in $work/row
    http GET /api/runs
    [ "$code" = 200 ] || return 1
    python3 - "$work/body" "$run_id" > "$work/row" << 'EOF'
import json, sys

body = json.load(open(sys.argv[1]))
# A list today; an object with the list in it, should the listing be paginated.
runs = body if isinstance(body, list) else body.get("runs") or body.get("items") or []
for r in runs:
    if r["run_id"] == int(sys.argv[2]) and r["end_state"] == "arrived" and r["samples"] > 0:
        took = r["ended_at"] - r["started_at"]
        print(f"run {r['run_id']} {r['end_state']}, {r['samples']} samples, {took:.1f} s")
        sys.exit(0)
sys.exit(1)
EOF
}
stored || fail "run $run_id is not in GET /api/runs as arrived: $(head -c 400 "$work/body")"
say "store   before: $(cat "$work/row")"

t0=$SECONDS
compose restart server || fail "podman-compose restart server failed (log: $work/compose.log)"
wait_for "the server's health check after its restart" server_healthy
stored || fail "after the restart, run $run_id is not in GET /api/runs as arrived: $(head -c 400 "$work/body")"
say "restart server restarted, healthy after $((SECONDS - t0)) s; store: $(cat "$work/row")"

# A restart keeps the container's own layer; a new container has only the volume.
t0=$SECONDS
podman rm -f -t 10 "$server" > /dev/null 2>&1 || fail "could not remove $server"
compose up -d server || fail "podman-compose up -d server failed (log: $work/compose.log)"
wait_for "the new server container's health check" server_healthy
stored || fail "in a new server container, run $run_id is not in GET /api/runs: $(head -c 400 "$work/body")"
say "renew   a new server container, healthy after $((SECONDS - t0)) s; store: $(cat "$work/row")"
volume_db=$(podman volume inspect -f '{{.Mountpoint}}' "${project}_runs")/runs.sqlite3
as_root test -s "$volume_db" || fail "no run store at $volume_db on the runs volume"
say "volume  ${project}_runs holds runs.sqlite3 ($(as_root stat -c %s "$volume_db") bytes)"
ugv_back() {
    http GET /api/ugvs/ugv1
    [ "$code" = 200 ] && [ "$(json 'd["connected"] and d["pose"] is not None')" = True ]
}
wait_for "ugv1 to reconnect to the new server by its service name" ugv_back
say "renew   ugv1 reconnected to ws://server:8000 and is seen again after $((SECONDS - t0)) s"

# --- 6. optional: the netem variant, as far as tc ---------------------------------------
if [ "$netem" -eq 1 ]; then
    t0=$SECONDS
    compose down || fail "podman-compose down failed (log: $work/compose.log)"
    compose_files=(-f docker-compose.yml -f docker-compose.netem.yml)
    NETEM_DELAY=150ms compose up -d server \
        || fail "podman-compose up with docker-compose.netem.yml failed (log: $work/compose.log)"
    entry=$(podman inspect -f '{{.Config.Entrypoint}}, user {{.Config.User}}, cap-add {{.HostConfig.CapAdd}}' "$server")
    say "netem   server under docker-compose.netem.yml: entrypoint $entry"
    settled() { ! running "$server" || podman healthcheck run "$server" > /dev/null 2>&1; }
    wait_for "the netem server to start or stop" settled
    log=$(podman logs "$server" 2>&1)
    if running "$server"; then
        qdisc=$(podman exec "$server" tc qdisc show dev eth0)
        case "$qdisc" in
            *netem*) say "netem   this kernel has netem: $qdisc" ;;
            *) fail "the netem server runs, but eth0 has no netem qdisc: $qdisc" ;;
        esac
    else
        exit_code=$(podman inspect -f '{{.State.ExitCode}}' "$server")
        case "$log" in
            *"ispace server ready"*) fail "the server started though tc failed: $log" ;;
            *"RTNETLINK answers: Operation not permitted"*) fail "tc was not permitted (NET_ADMIN or root missing): $log" ;;
            *"Error: Specified qdisc kind is unknown."*"netem-entrypoint: tc could not add a netem qdisc"*)
                say "netem   as far as tc, which refused (exit $exit_code), as it must on this kernel:"
                printf '%s\n' "$log" | sed 's/^/            /'
                ;;
            *) fail "the netem server stopped (exit $exit_code) before tc, or for another reason: $log" ;;
        esac
    fi
    say "netem   checked in $((SECONDS - t0)) s"
fi

status=0

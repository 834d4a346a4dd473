#!/usr/bin/env bash
# Container smoke test: build the image from the Dockerfile with buildah, serve from it,
# and plan one motion through it from outside the container.
#
# Runs as root on a Debian machine without a Docker engine or registry access
# (see shared/notes/containers.md): the base image is a local debootstrap of bookworm
# with Debian's python3, built once and kept as localhost/pybase:bookworm.
#
#   bash tests/container/smoke.sh
#
# Environment: SMOKE_TIMEOUT (whole-run bound, s; default 2400), SMOKE_IMAGE (tag of the
# built image; default localhost/holoplan:smoke).
# The last line is `container smoke: N passed, M failed`.
set -euo pipefail

SMOKE_TIMEOUT=${SMOKE_TIMEOUT:-2400}
if [[ -z ${_SMOKE_BOUNDED:-} ]]; then
    # Re-run under one overall deadline; timeout signals this script's whole process group.
    export _SMOKE_BOUNDED=1
    exec timeout --kill-after=30 "$SMOKE_TIMEOUT" bash "$0" "$@"
fi

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
BASE_IMAGE=localhost/pybase:bookworm
IMAGE=${SMOKE_IMAGE:-localhost/holoplan:smoke}
HEALTH_WAIT=60        # s for the server to answer /healthz
STOP_WAIT=15          # s for the server to exit after SIGTERM
CA_BUNDLE=/etc/ssl/certs/ca-certificates.crt

container=""
server_pid=""
rootfs=""
workdir=$(mktemp -d /tmp/holoplan-smoke.XXXXXX)
passed=0

log() { printf '[smoke %4ds] %s\n' "$SECONDS" "$*"; }

cleanup() {
    local rc=$?
    set +e
    if [[ -n $server_pid ]] && kill -0 "$server_pid" 2>/dev/null; then
        # The server was started with setsid: its process group holds buildah and uvicorn.
        kill -TERM -- "-$server_pid" 2>/dev/null
        for _ in $(seq "$STOP_WAIT"); do
            kill -0 "$server_pid" 2>/dev/null || break
            sleep 1
        done
        kill -KILL -- "-$server_pid" 2>/dev/null
        wait "$server_pid" 2>/dev/null
    fi
    [[ -n $container ]] && buildah rm "$container" >/dev/null 2>&1
    [[ -n $rootfs ]] && rm -rf --one-file-system "$rootfs"
    if ((passed == 0)) && [[ -f $workdir/server.log ]]; then
        echo "--- server log (last 40 lines) ---"
        tail -n 40 "$workdir/server.log"
    fi
    rm -rf "$workdir"
    if ((passed == 1 && rc == 0)); then
        echo "container smoke: 1 passed, 0 failed"
    else
        echo "container smoke: 0 passed, 1 failed"
        ((rc != 0)) || rc=1
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 143' TERM INT

# --- tools ---------------------------------------------------------------------------
missing=()
for tool in buildah podman debootstrap; do
    command -v "$tool" >/dev/null || missing+=("$tool")
done
if ((${#missing[@]})); then
    log "installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    timeout 600 apt-get update -qq
    timeout 900 apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
command -v python3 >/dev/null || { echo "python3 is needed on the host" >&2; exit 1; }

# --- local base image ----------------------------------------------------------------
if podman image exists "$BASE_IMAGE"; then
    log "base image $BASE_IMAGE present"
else
    # The mirror this machine's apt already uses (deb822 or one-line sources).
    mirror=$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
    if [[ -z $mirror && -f /etc/apt/sources.list ]]; then
        mirror=$(awk '$1 == "deb" {print $2; exit}' /etc/apt/sources.list)
    fi
    [[ -n $mirror ]] || { echo "no Debian mirror found in the apt sources" >&2; exit 1; }
    log "debootstrapping $BASE_IMAGE from $mirror"
    rootfs=$(mktemp -d /tmp/pybase-rootfs.XXXXXX)
    timeout 900 debootstrap --variant=minbase \
        --include=python3,python3-venv,python3-pip,ca-certificates \
        bookworm "$rootfs" "$mirror" >"$workdir/debootstrap.log" 2>&1 \
        || { tail -n 30 "$workdir/debootstrap.log"; exit 1; }
    tar -C "$rootfs" -c . | podman import --quiet - "$BASE_IMAGE" >/dev/null
    rm -rf --one-file-system "$rootfs"
    rootfs=""
    log "base image built"
fi

# --- project image -------------------------------------------------------------------
# --format docker keeps HEALTHCHECK (the OCI format has no field for it);
# the CA bundle mount lets pip inside the build trust this machine's TLS chain.
log "building $IMAGE"
build_start=$SECONDS
timeout 1800 buildah bud --isolation chroot --network=host --format docker --layers \
    -v "$CA_BUNDLE:$CA_BUNDLE:ro" \
    --build-arg BASE_IMAGE="$BASE_IMAGE" -t "$IMAGE" "$ROOT" >"$workdir/build.log" 2>&1 \
    || { tail -n 40 "$workdir/build.log"; exit 1; }
log "image built in $((SECONDS - build_start)) s"

buildah inspect --type image "$IMAGE" >"$workdir/image.json"
# The image's CMD and HEALTHCHECK test, NUL-separated, to run exactly what the image declares.
python3 - "$workdir/image.json" "$workdir" <<'EOF'
import json, sys
cfg = json.load(open(sys.argv[1]))["Docker"]["config"]
health = (cfg.get("Healthcheck") or {}).get("Test") or []
if health[:1] != ["CMD"] or len(health) < 2:
    sys.exit(f"image has no exec-form HEALTHCHECK: {health!r}")
if not cfg.get("Cmd"):
    sys.exit("image has no CMD")
if cfg.get("User") in (None, "", "root", "0"):
    sys.exit(f"image USER is {cfg.get('User')!r}, want a non-root user")
open(f"{sys.argv[2]}/cmd", "w").write("\0".join(cfg["Cmd"]) + "\0")
open(f"{sys.argv[2]}/health", "w").write("\0".join(health[1:]) + "\0")
EOF
mapfile -d '' server_cmd <"$workdir/cmd"
mapfile -d '' health_cmd <"$workdir/health"

# --- serve ---------------------------------------------------------------------------
container=$(buildah from "$IMAGE")
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
run_env=(-e HOLOPLAN_HOST=127.0.0.1 -e "HOLOPLAN_PORT=$port")
log "starting '${server_cmd[*]}' in $container on 127.0.0.1:$port"
setsid buildah run --isolation chroot --network=host "${run_env[@]}" "$container" -- \
    "${server_cmd[@]}" >"$workdir/server.log" 2>&1 </dev/null &
server_pid=$!

base_url="http://127.0.0.1:$port"
deadline=$((SECONDS + HEALTH_WAIT))
until python3 -c "import urllib.request as u; u.urlopen('$base_url/healthz', timeout=2)" 2>/dev/null; do
    kill -0 "$server_pid" 2>/dev/null || { echo "server exited before answering" >&2; exit 1; }
    ((SECONDS < deadline)) || { echo "no /healthz answer in $HEALTH_WAIT s" >&2; exit 1; }
    sleep 1
done
log "server healthy"
# The image's warm kernel cache is used: startup compiled nothing (a cold compile takes
# about 10 s; loading the cache well under 2).
ready=$(grep -o 'compiled kernels ready in [0-9.]* s' "$workdir/server.log" | grep -o '[0-9.]*' | head -n 1)
[[ -n $ready ]] || { cat "$workdir/server.log" >&2; echo "no warm-up line in the server log" >&2; exit 1; }
python3 -c "import sys; sys.exit(0 if float('$ready') < 2.0 else 1)" \
    || { echo "startup took $ready s to compile: the image's kernel cache was not used" >&2; exit 1; }
log "compiled kernels loaded from the image's cache in $ready s"

# --- checks --------------------------------------------------------------------------
# From outside: plan, validation, log download, and the owner of the listening socket.
python3 - "$base_url" "$port" <<'EOF'
import json, sys, urllib.request

base, port = sys.argv[1], int(sys.argv[2])
MCAP_MAGIC = b"\x89MCAP0\r\n"
req = urllib.request.Request(
    f"{base}/plan",
    data=json.dumps(
        {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4}
    ).encode(),
    headers={"Content-Type": "application/json"},
    method="POST",
)
with urllib.request.urlopen(req, timeout=60) as r:
    assert r.status == 200, f"POST /plan: {r.status}"
    body = json.load(r)
assert body["validation"]["passed"] is True, f"validation: {body['validation']!r}"
assert body["log_url"], "no log_url"
with urllib.request.urlopen(base + body["log_url"], timeout=30) as r:
    assert r.status == 200, f"GET {body['log_url']}: {r.status}"
    log = r.read()
assert log.startswith(MCAP_MAGIC), f"log is not MCAP: {log[:8]!r}"
print(f"POST /plan -> 200, validation passed, {len(log)} byte MCAP log")
with urllib.request.urlopen(base + body["figure_url"], timeout=60) as r:
    assert r.status == 200, f"GET {body['figure_url']}: {r.status}"
    assert r.headers["Content-Type"] == "image/png", r.headers["Content-Type"]
    png = r.read()
assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 20_000, f"figure: {png[:8]!r}"
print(f"GET {body['figure_url']} -> {len(png)} byte PNG")

# /proc/net/tcp: local address 0100007F:PORT (127.0.0.1), state 0A (LISTEN), then uid.
uids = {
    int(f[7])
    for line in open("/proc/net/tcp").read().splitlines()[1:]
    if (f := line.split())[1] == f"0100007F:{port:04X}" and f[3] == "0A"
}
assert uids and 0 not in uids, f"listening socket owned by uid {uids}"
print(f"server socket owned by uid {uids.pop()}")
EOF

uid=$(buildah run --isolation chroot --network=host "$container" -- id -u)
[[ $uid =~ ^[0-9]+$ && $uid != 0 ]] || { echo "container user uid is '$uid'" >&2; exit 1; }
log "container runs as uid $uid"

buildah run --isolation chroot --network=host "${run_env[@]}" "$container" -- "${health_cmd[@]}" \
    || { echo "the image's HEALTHCHECK failed against the running server" >&2; exit 1; }
log "image HEALTHCHECK passes"

passed=1
log "done"

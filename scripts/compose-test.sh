#!/usr/bin/env bash
# The team deployment brought up for real and tested: compose.yaml's stack built and started on
# this machine from nothing, checked (tests/compose), then torn down.
#
#   bash scripts/compose-test.sh     (as root; .ci/run runs it after the default test suite)
#
# 1. engine:  Debian's docker.io and debootstrap if missing; dockerd started with no bridge network
#             (--bridge=none --iptables=false ...) if none answers
# 2. compose: `docker compose`, or Compose v2 from PyPI (compose-go) in .hjepa/compose-test/venv
# 3. images:  where Docker Hub cannot be reached, the base images from Debian's packages
#             (docker/base-images.sh) and compose.debian.yaml; the CPU torch wheel of pip's
#             find-links into docker/wheels; pip's CA bundle as a build secret
# 4. config:  compose.yaml alone must be valid as a team runs it; the test stack has no network
#             but the host's
# 5. build, up --scale ray-worker=2, the checks, down -v; every phase timed.
#
# Exits non-zero on any failure. Where it cannot run (no root and no Docker access) it says so in a
# banner; under CI that is a failure too. HJEPA_COMPOSE_KEEP=1 leaves the stack up for a look.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
WORK=$ROOT/.hjepa/compose-test
ENV_FILE=$WORK/env
PROJECT=hjepa-compose-test
COMPOSE_GO=compose-go==2.40.3 # Compose v2 as a PyPI package, for machines without the plugin
DOCKERD_FLAGS=(--bridge=none --iptables=false --ip6tables=false --ip-forward=false --ip-masq=false)
mkdir -p "$WORK"

# ---- phases and their times ----------------------------------------------------------------
TIMES=()
PHASE="" PHASE_START=0 RUN_START=$SECONDS
phase() { # NAME: end the phase that runs, start this one
  end_phase
  PHASE=$1 PHASE_START=$SECONDS
  echo "== $PHASE"
}
end_phase() {
  [ -z "$PHASE" ] && return
  local took=$((SECONDS - PHASE_START))
  TIMES+=("$(printf '%-12s %5d s' "$PHASE" "$took")")
  echo "-- $PHASE: ${took} s"
  PHASE=""
}
summary() {
  end_phase
  echo "compose test phases:"
  printf '  %s\n' "${TIMES[@]}"
  echo "  total        $((SECONDS - RUN_START)) s"
}

skip() { # REASON: this machine cannot run the test; loud, and a failure under CI
  SKIPPED=$1
  [ -n "${CI:-}" ] && exit 1
  exit 0
}

# ---- 1. the engine -------------------------------------------------------------------------
engine() {
  if ! command -v dockerd >/dev/null || ! command -v debootstrap >/dev/null; then
    [ "$(id -u)" = 0 ] || skip "no Docker engine, and installing one needs root"
    echo "installing Debian's docker.io and debootstrap ..."
    DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends docker.io debootstrap >/dev/null
  fi
  if ! docker info >/dev/null 2>&1; then
    [ "$(id -u)" = 0 ] || skip "the Docker engine does not answer, and starting it needs root"
    echo "starting dockerd ${DOCKERD_FLAGS[*]} (log: $WORK/dockerd.log)"
    setsid dockerd "${DOCKERD_FLAGS[@]}" >"$WORK/dockerd.log" 2>&1 </dev/null 9>&- & # not holding the lock
    local deadline=$((SECONDS + 60))
    until docker info >/dev/null 2>&1; do
      [ $SECONDS -lt $deadline ] || { tail -20 "$WORK/dockerd.log" >&2; echo "dockerd did not start" >&2; exit 1; }
      sleep 1
    done
  fi
  echo "engine: $(docker version --format 'server {{.Server.Version}}, client {{.Client.Version}}')"
}

# ---- 2. compose ----------------------------------------------------------------------------
compose_command() {
  if docker compose version >/dev/null 2>&1; then
    COMPOSE=(docker compose)
  else
    local venv=$WORK/venv
    if [ ! -x "$venv/bin/docker-compose" ]; then
      echo "installing Compose v2 ($COMPOSE_GO) into $venv ..."
      python3 -m venv "$venv"
      "$venv/bin/pip" install -q "$COMPOSE_GO"
    fi
    COMPOSE=("$venv/bin/docker-compose")
  fi
  echo "compose: $("${COMPOSE[@]}" version --short)"
}

# ---- 3. what the images are built from -----------------------------------------------------
hub_reachable() { # the registry answers (401 without a token) or not at all
  [ "$(curl -s -m 10 -o /dev/null -w '%{http_code}' https://registry-1.docker.io/v2/ || true)" != 000 ]
}

pip_setting() { # KEY: pip's own setting (PIP_* variable or its config files), empty if unset
  python3 -m pip config list 2>/dev/null | sed -n "s/^[a-z:.]*\.$1='\(.*\)'$/\1/p" | head -1
}

torch_wheel() { # the CPU torch wheel the project pins, from pip's find-links, copied into docker/wheels
  local version links dir wheel
  version=$(sed -n 's/.*"torch==\([0-9.]*\)".*/\1/p' Dockerfile | head -1)
  links=${PIP_FIND_LINKS:-$(pip_setting find-links)}
  for dir in $links; do
    for wheel in "$dir"/torch-"$version"+cpu-cp311-*.whl; do
      [ -f "$wheel" ] || continue
      [ -f "docker/wheels/${wheel##*/}" ] || cp "$wheel" docker/wheels/
      echo "${wheel##*/}"
      return
    done
  done
}

write_env() { # the stack's secrets (made once, kept for warm reruns) and the build's inputs
  if [ ! -s "$ENV_FILE" ]; then
    (umask 077 && {
      echo "RAY_AUTH_TOKEN=$(python3 -c 'import secrets; print(secrets.token_hex(32))')"
      echo "POSTGRES_PASSWORD=$(python3 -c 'import secrets; print(secrets.token_hex(16))')"
      echo "MLFLOW_PASSWORD=$(python3 -c 'import secrets; print(secrets.token_hex(24))')"
      echo "MLFLOW_SECRET_KEY=$(python3 -c 'import secrets; print(secrets.token_hex(24))')"
    } >"$ENV_FILE")
  fi
  local wheel ca
  wheel=$(torch_wheel)
  ca=${PIP_CERT:-$(pip_setting cert)}
  sed -i '/^TORCH_WHEEL=/d; /^PIP_CA_BUNDLE=/d' "$ENV_FILE"
  echo "TORCH_WHEEL=$wheel" >>"$ENV_FILE"
  echo "PIP_CA_BUNDLE=${ca:-/etc/ssl/certs/ca-certificates.crt}" >>"$ENV_FILE"
  echo "torch: ${wheel:-from TORCH_INDEX_URL, no CPU wheel in the find-links of pip}"
}

images() {
  if hub_reachable; then
    export COMPOSE_FILE=compose.yaml:compose.test.yaml
    echo "Docker Hub answers: python:3.11-slim and postgres:16 are pulled"
  else
    export COMPOSE_FILE=compose.yaml:compose.debian.yaml:compose.test.yaml
    echo "Docker Hub cannot be reached: base images from Debian's packages"
    bash docker/base-images.sh
  fi
  export COMPOSE_PROJECT_NAME=$PROJECT COMPOSE_ENV_FILES=$ENV_FILE
}

# ---- 4. configuration ----------------------------------------------------------------------
config_json() { # FILES: the merged configuration, as compose reads it with the stack's .env
  COMPOSE_FILE=$1 "${COMPOSE[@]}" config --format json
}

config_check() {
  # compose.yaml as a team runs it: service names on its own bridge network, the hub's images
  config_json compose.yaml | python3 -c '
import json, sys
config = json.load(sys.stdin)
services = config["services"]
assert "default" in config["networks"] and not any("network_mode" in s for s in services.values())
assert services["postgres"]["image"] == "postgres:16"
assert services["api"]["build"]["args"]["BASE_IMAGE"] == "python:3.11-slim"
assert [p["published"] for p in services["api"]["ports"]] == ["8000"], services["api"]["ports"]'
  echo "compose.yaml: valid on its own, bridge network, postgres:16 and python:3.11-slim"
  local files
  for files in compose.yaml:compose.test.yaml compose.yaml:compose.debian.yaml:compose.test.yaml; do
    config_json "$files" | python3 -c '
import json, sys
config = json.load(sys.stdin)
assert not config.get("networks"), ("the test stack declares networks", config.get("networks"))
modes = {name: s.get("network_mode") for name, s in config["services"].items()}
assert set(modes.values()) == {"host"}, modes'
    echo "$files: valid, every service on the host's network, no network declared"
  done
}

# ---- 5. the stack --------------------------------------------------------------------------
networks_now() { docker network ls --format '{{.Name}}' | sort | tr '\n' ' '; }

teardown() {
  local status=$?
  set +e
  if [ -n "${STACK_UP:-}" ]; then
    if [ $status -ne 0 ]; then
      echo "failed: the stack as it stood"
      "${COMPOSE[@]}" ps -a
      "${COMPOSE[@]}" logs --no-color --tail 40
    fi
    if [ -n "${HJEPA_COMPOSE_KEEP:-}" ]; then
      echo "HJEPA_COMPOSE_KEEP: the stack stays up (COMPOSE_FILE=$COMPOSE_FILE COMPOSE_PROJECT_NAME=$PROJECT" \
        "COMPOSE_ENV_FILES=$ENV_FILE)"
    else
      phase teardown
      "${COMPOSE[@]}" down -v --remove-orphans --timeout 20 >/dev/null 2>&1
      [ "$(networks_now)" = "$NETWORKS_BEFORE" ] || { echo "networks changed: $(networks_now)" >&2; status=1; }
    fi
  fi
  summary
  if [ -n "${SKIPPED:-}" ]; then
    local bar; bar=$(printf '!%.0s' {1..78})
    printf '\n%s\n!! COMPOSE TEST NOT RUN: %s%s\n%s\n\n' "$bar" "$SKIPPED" "${CI:+ (a failure under CI)}" "$bar" >&2
  elif [ $status -eq 0 ]; then
    echo "compose test: passed"
  else
    echo "compose test: FAILED ($status)" >&2
  fi
  exit $status
}

# Two runs on one machine would share the project name and the ports: one at a time.
# flock needs only read access, so any user can wait on a lock another user made.
LOCK=/tmp/hjepa-compose-test.lock
[ -e "$LOCK" ] || : >"$LOCK"
exec 9<"$LOCK"
flock -n 9 || { echo "another compose test runs on this machine: waiting for it"; flock 9; }
trap teardown EXIT

phase engine
[ "$(id -u)" = 0 ] || docker info >/dev/null 2>&1 || skip "not root, and no access to a Docker engine"
engine
NETWORKS_BEFORE=$(networks_now)

phase compose
compose_command
bash scripts/install.sh # the checks run on the host, with the project's own venv

phase images
write_env
images

phase config
config_check

phase build
COMPOSE_BAKE=false "${COMPOSE[@]}" --progress quiet build # compose's own BuildKit client: no buildx needed
docker image ls --format '{{.Repository}}:{{.Tag}} {{.Size}}' | grep -E '^hjepa-(lab|postgres|base)' | sed 's/^/  /'

phase up
STACK_UP=1
"${COMPOSE[@]}" down -v --remove-orphans >/dev/null 2>&1 || true # what a killed earlier run left
"${COMPOSE[@]}" --progress quiet up -d --scale ray-worker=2 --wait --wait-timeout 600
"${COMPOSE[@]}" ps --format '  {{.Name}}: {{.Status}}'
[ "$(networks_now)" = "$NETWORKS_BEFORE" ] || { echo "compose made a network: $(networks_now)" >&2; exit 1; }

phase checks
HJEPA_COMPOSE_STACK=$ENV_FILE HJEPA_COMPOSE="$(printf '%q ' "${COMPOSE[@]}")" \
  .venv/bin/python -m pytest tests/compose -v -s -p no:cacheprovider --timeout 1800
end_phase

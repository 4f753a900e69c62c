#!/usr/bin/env bash
# Build ArduCopter SITL (board sitl, target copter) from an ArduPilot checkout OUTSIDE this
# repository and record where it is in .sitl/ardupilot.env, which tests/sitl/ardupilot_sitl.py reads.
#
#   ARDUPILOT_SRC=/work/sitl/ardupilot scripts/sitl/build-ardupilot.sh
#
# ARDUPILOT_SRC must be an ArduPilot checkout whose SITL submodules are already in place (this
# script never clones or updates anything: waf runs with --no-submodule-update). The Python
# packages waf's generators need go into a venv at $ARDUPILOT_SRC/.venv-sitl. Idempotent: a rerun
# on a built tree skips venv and configure and only runs waf's (no-op) incremental build.
#
# Env: SITL_JOBS (default: nproc) parallel compile jobs; SITL_RECONFIGURE=1 forces `waf configure`.
set -euo pipefail

die() { echo "build-ardupilot.sh: $*" >&2; exit 1; }

repo_root=$(cd "$(dirname "$0")/../.." && pwd)
env_file="$repo_root/.sitl/ardupilot.env"

[[ -n "${ARDUPILOT_SRC:-}" ]] ||
  die "ARDUPILOT_SRC is not set: set ARDUPILOT_SRC to an ArduPilot checkout (e.g. ARDUPILOT_SRC=/work/sitl/ardupilot $0)"
[[ -d "$ARDUPILOT_SRC" ]] || die "ARDUPILOT_SRC=$ARDUPILOT_SRC is not a directory"
ARDUPILOT_SRC=$(cd "$ARDUPILOT_SRC" && pwd)
[[ -f "$ARDUPILOT_SRC/waf" && -f "$ARDUPILOT_SRC/wscript" && -f "$ARDUPILOT_SRC/ArduCopter/version.h" &&
   -d "$ARDUPILOT_SRC/libraries/AP_HAL_SITL" ]] ||
  die "ARDUPILOT_SRC=$ARDUPILOT_SRC is not an ArduPilot tree (no waf / wscript / ArduCopter/version.h / libraries/AP_HAL_SITL)"
case "$ARDUPILOT_SRC/" in
  "$repo_root"/*) die "ARDUPILOT_SRC=$ARDUPILOT_SRC is inside this repository; keep ArduPilot (code and build) outside $repo_root" ;;
esac

# --- submodules: path and one file that proves it is checked out -----------------------------
# (the others in .gitmodules -- ChibiOS, gtest, gbenchmark, gsoap, Micro-*, CrashDebug -- are not
# needed for `./waf copter` on board sitl)
missing=()
while read -r path probe; do
  [[ -e "$ARDUPILOT_SRC/$path/$probe" ]] || missing+=("$path")
done <<'EOF'
modules/waf waflib/Context.py
modules/mavlink message_definitions/v1.0/ardupilotmega.xml
modules/mavlink/pymavlink generator/mavgen.py
modules/DroneCAN/libcanard canard.c
modules/DroneCAN/dronecan_dsdlc dronecan_dsdlc.py
modules/DroneCAN/pydronecan dronecan/__init__.py
modules/DroneCAN/DSDL uavcan/protocol/341.NodeStatus.uavcan
modules/littlefs lfs.c
modules/lwip src/core/tcp.c
EOF
if ((${#missing[@]})); then
  {
    echo "build-ardupilot.sh: submodule(s) missing in $ARDUPILOT_SRC:"
    for m in "${missing[@]}"; do
      if [[ "$m" == modules/mavlink/pymavlink ]]; then
        url="https://github.com/ArduPilot/pymavlink.git (nested: modules/mavlink/.gitmodules)"
        rec=$(git -C "$ARDUPILOT_SRC/modules/mavlink" ls-tree HEAD pymavlink 2>/dev/null | awk '{print $3}' || true)
      else
        key=$(git config -f "$ARDUPILOT_SRC/.gitmodules" --get-regexp '^submodule\..*\.path$' 2>/dev/null |
              awk -v p="$m" '$2 == p {print $1}' || true)
        url=""
        [[ -n "$key" ]] && url=$(git config -f "$ARDUPILOT_SRC/.gitmodules" --get "${key%.path}.url" 2>/dev/null || true)
        rec=$(git -C "$ARDUPILOT_SRC" ls-tree HEAD "$m" 2>/dev/null | awk '{print $3}' || true)
      fi
      echo "  $m  (from ${url:-see .gitmodules}, commit ${rec:-?})"
    done
    echo "Get each with 'git -C $ARDUPILOT_SRC submodule update --init <path>' where github is reachable,"
    echo "else clone a local mirror of it into <path> and check out the commit shown (for modules/lwip,"
    echo "whose recorded commit is gone upstream, master builds)."
  } >&2
  exit 1
fi

# --- Python venv for waf and the MAVLink/DroneCAN generators (outside the repository) ---------
venv="$ARDUPILOT_SRC/.venv-sitl"
pkgs=('empy==3.3.4' pexpect future lxml pymavlink dronecan)
if [[ ! -x "$venv/bin/python" ]]; then
  echo "== creating venv $venv"
  python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c 'import em, pexpect, future, lxml, pymavlink, dronecan; assert em.__version__ == "3.3.4"' 2>/dev/null; then
  echo "== installing build Python packages into $venv"
  "$venv/bin/pip" install -q "${pkgs[@]}"
fi
export PATH="$venv/bin:$PATH" VIRTUAL_ENV="$venv"

for tool in gcc g++ git; do
  command -v "$tool" >/dev/null || die "'$tool' not found: install it (Debian: apt-get update && apt-get install -y build-essential git)"
done

# --- configure (only when not yet configured for sitl) ----------------------------------------
cd "$ARDUPILOT_SRC"
jobs=${SITL_JOBS:-$(nproc)}
# (build/c4che/_cache.py names the board waf is configured for now)
if [[ "${SITL_RECONFIGURE:-0}" == 1 || ! -f build/sitl/ap_config.h || ! -f build/c4che/sitl_cache.py ]] ||
   ! grep -qx "BOARD = 'sitl'" build/c4che/_cache.py 2>/dev/null; then
  echo "== ./waf configure --board sitl in $ARDUPILOT_SRC"
  ./waf configure --board sitl --no-submodule-update
fi

# --- build -----------------------------------------------------------------------------------
echo "== ./waf copter -j$jobs (a first build takes ~16 min on 2 cores)"
t0=$(date +%s)
./waf copter -j"$jobs" --no-submodule-update
t1=$(date +%s)
bin="$ARDUPILOT_SRC/build/sitl/bin/arducopter"
[[ -x "$bin" ]] || die "build finished but $bin is missing"

fw=$(sed -n 's/^#define THISFIRMWARE "\(.*\)"$/\1/p' ArduCopter/version.h)
githash=$(sed -n 's/^#define GIT_VERSION "\(.*\)"$/\1/p' build/sitl/ap_version.h 2>/dev/null || true)
commit=$(git -C "$ARDUPILOT_SRC" rev-parse HEAD 2>/dev/null || echo unknown)
echo "== built in $((t1 - t0)) s"
echo "binary:  $bin"
echo "version: ${fw:-unknown} (${githash:-?}) commit $commit"

mkdir -p "$(dirname "$env_file")"
tmp="$env_file.tmp.$$"
{
  echo "# written by scripts/sitl/build-ardupilot.sh on $(date -u +%Y-%m-%dT%H:%M:%SZ); machine-specific, do not commit"
  echo "ARDUPILOT_SRC=$ARDUPILOT_SRC"
  echo "ARDUCOPTER_BIN=$bin"
  echo "ARDUCOPTER_VERSION=${fw:-unknown} (${githash:-?})"
  echo "ARDUPILOT_COMMIT=$commit"
} >"$tmp"
mv "$tmp" "$env_file"
echo "wrote $env_file"

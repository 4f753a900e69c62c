#!/usr/bin/env bash
# Build ArduPilot SITL (board sitl; ArduCopter, ArduPlane and Rover by default) from an ArduPilot
# checkout OUTSIDE this repository and record where the binaries are in .sitl/ardupilot.env, which
# tests/sitl/ardupilot_sitl.py (copter) and tests/sitl/vehicle_types_sitl.py (plane, rover) read.
#
#   ARDUPILOT_SRC=/work/sitl/ardupilot scripts/sitl/build-ardupilot.sh
#   ARDUPILOT_SRC=/work/sitl/ardupilot SITL_VEHICLES=plane scripts/sitl/build-ardupilot.sh
#
# ARDUPILOT_SRC must be an ArduPilot checkout whose SITL submodules are already in place (this
# script never clones or updates anything: waf runs with --no-submodule-update). The Python
# packages waf's generators need go into a venv at $ARDUPILOT_SRC/.venv-sitl. Idempotent: a rerun
# on a built tree skips venv and configure and only runs waf's (no-op) incremental build.
#
# Env: SITL_VEHICLES (default "copter plane rover"; waf targets, one build each) which vehicles to
# build; SITL_JOBS (default: nproc) parallel compile jobs; SITL_RECONFIGURE=1 forces `waf configure`.
# The env file lists every vehicle whose binary exists (built now or by an earlier run), so building
# one vehicle later keeps the others' lines.
set -euo pipefail

die() { echo "build-ardupilot.sh: $*" >&2; exit 1; }

# waf target -> binary name, source dir (for version.h), env key prefix
declare -A BIN_OF=([copter]=arducopter [plane]=arduplane [rover]=ardurover)
declare -A DIR_OF=([copter]=ArduCopter [plane]=ArduPlane [rover]=Rover)
declare -A KEY_OF=([copter]=ARDUCOPTER [plane]=ARDUPLANE [rover]=ARDUROVER)
read -r -a vehicles <<<"${SITL_VEHICLES:-copter plane rover}"
((${#vehicles[@]})) || die "SITL_VEHICLES is empty: name one or more of: copter plane rover"
for v in "${vehicles[@]}"; do
  [[ -n "${BIN_OF[$v]:-}" ]] || die "SITL_VEHICLES: unknown vehicle '$v' (known: copter plane rover)"
done

repo_root=$(cd "$(dirname "$0")/../.." && pwd)
env_file="$repo_root/.sitl/ardupilot.env"

[[ -n "${ARDUPILOT_SRC:-}" ]] ||
  die "ARDUPILOT_SRC is not set: set ARDUPILOT_SRC to an ArduPilot checkout (e.g. ARDUPILOT_SRC=/work/sitl/ardupilot $0)"
[[ -d "$ARDUPILOT_SRC" ]] || die "ARDUPILOT_SRC=$ARDUPILOT_SRC is not a directory"
ARDUPILOT_SRC=$(cd "$ARDUPILOT_SRC" && pwd)
[[ -f "$ARDUPILOT_SRC/waf" && -f "$ARDUPILOT_SRC/wscript" && -f "$ARDUPILOT_SRC/ArduCopter/version.h" &&
   -d "$ARDUPILOT_SRC/libraries/AP_HAL_SITL" ]] ||
  die "ARDUPILOT_SRC=$ARDUPILOT_SRC is not an ArduPilot tree (no waf / wscript / ArduCopter/version.h / libraries/AP_HAL_SITL)"
for v in "${vehicles[@]}"; do
  [[ -f "$ARDUPILOT_SRC/${DIR_OF[$v]}/version.h" ]] ||
    die "ARDUPILOT_SRC=$ARDUPILOT_SRC has no ${DIR_OF[$v]}/version.h: it cannot build '$v'"
done
case "$ARDUPILOT_SRC/" in
  "$repo_root"/*) die "ARDUPILOT_SRC=$ARDUPILOT_SRC is inside this repository; keep ArduPilot (code and build) outside $repo_root" ;;
esac

# --- submodules: path and one file that proves it is checked out -----------------------------
# (the others in .gitmodules -- ChibiOS, gtest, gbenchmark, gsoap, Micro-*, CrashDebug -- are not
# needed for `./waf copter`, `./waf plane` or `./waf rover` on board sitl)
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

# --- build: one waf run per vehicle (each takes ~15 min from scratch on 2 cores) -------------
declare -A built_s=()
for v in "${vehicles[@]}"; do
  echo "== ./waf $v -j$jobs"
  t0=$(date +%s)
  ./waf "$v" -j"$jobs" --no-submodule-update
  t1=$(date +%s)
  built_s[$v]=$((t1 - t0))
  bin="$ARDUPILOT_SRC/build/sitl/bin/${BIN_OF[$v]}"
  [[ -x "$bin" ]] || die "build of '$v' finished but $bin is missing"
  echo "== $v built in ${built_s[$v]} s: $bin"
done

githash=$(sed -n 's/^#define GIT_VERSION "\(.*\)"$/\1/p' build/sitl/ap_version.h 2>/dev/null || true)
commit=$(git -C "$ARDUPILOT_SRC" rev-parse HEAD 2>/dev/null || echo unknown)

mkdir -p "$(dirname "$env_file")"
tmp="$env_file.tmp.$$"
{
  echo "# written by scripts/sitl/build-ardupilot.sh on $(date -u +%Y-%m-%dT%H:%M:%SZ); machine-specific, do not commit"
  echo "ARDUPILOT_SRC=$ARDUPILOT_SRC"
  for v in copter plane rover; do  # every vehicle whose binary is there, built now or before
    bin="$ARDUPILOT_SRC/build/sitl/bin/${BIN_OF[$v]}"
    [[ -x "$bin" ]] || continue
    fw=$(sed -n 's/^#define THISFIRMWARE "\(.*\)"$/\1/p' "${DIR_OF[$v]}/version.h")
    echo "${KEY_OF[$v]}_BIN=$bin"
    echo "${KEY_OF[$v]}_VERSION=${fw:-unknown} (${githash:-?})"
    echo "version: ${fw:-unknown} (${githash:-?}) $bin" >&2
  done
  echo "ARDUPILOT_COMMIT=$commit"
} >"$tmp"
mv "$tmp" "$env_file"
echo "commit $commit"
echo "wrote $env_file"

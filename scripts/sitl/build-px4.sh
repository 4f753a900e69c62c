#!/usr/bin/env bash
# Build PX4 SITL (px4_sitl_default, SIH simulator, headless) from a checkout OUTSIDE this repository
# and record where it is in .sitl/px4.env, which tests/sitl/px4_sitl.py reads.
#
#   PX4_SRC=/work/sitl/px4 scripts/sitl/build-px4.sh
#
# PX4_SRC must be a PX4 checkout (v1.15.2 tested) whose submodules are already in place (this
# script never clones anything: GIT_SUBMODULES_ARE_EVIL=1 keeps PX4's own submodule update off).
# The Micro-XRCE-DDS client clones eProsima/Micro-CDR at build time; where github is out of reach,
# point MICRO_CDR_GIT at a local clone of it (default: /work/.mirror/eProsima+Micro-CDR/repo when it
# exists) and the clone is redirected there via git's url.<local>.insteadOf (env only, no git config
# is written). Idempotent: a second run only re-runs the (no-op) incremental build.
#
# Opt-in PX4_SIH_FW_FIX=1: first apply scripts/sitl/px4-sih-fw-fix.patch (upstream PR #24034's SIH
# airplane fix, ported to v1.15.2) to PX4_SRC -- give it a COPY of the v1.15.2 tree, since the
# quad tests use the unpatched one -- and record that build as PX4_FW_SRC / PX4_FW_BUILD in
# .sitl/px4.env (the other lines are kept). Refuses a tree whose HEAD is not v1.15.2; skips the
# patch when it is applied already. PX4_MAKE_JOBS=N passes -jN to the build (ninja's default is
# nproc + 2).
#
#   PX4_SIH_FW_FIX=1 PX4_SRC=/work/sitl/px4-fw PX4_MAKE_JOBS=2 nice -n 19 scripts/sitl/build-px4.sh
set -euo pipefail

die() { echo "build-px4.sh: $*" >&2; exit 1; }

repo_root=$(cd "$(dirname "$0")/../.." && pwd)
env_file="$repo_root/.sitl/px4.env"

[[ -n "${PX4_SRC:-}" ]] || die "PX4_SRC is not set: set PX4_SRC to a PX4 v1.15 checkout (e.g. PX4_SRC=/work/sitl/px4 $0)"
[[ -d "$PX4_SRC" ]] || die "PX4_SRC=$PX4_SRC is not a directory"
PX4_SRC=$(cd "$PX4_SRC" && pwd)
[[ -f "$PX4_SRC/Makefile" && -f "$PX4_SRC/boards/px4/sitl/default.px4board" && -d "$PX4_SRC/ROMFS/px4fmu_common" ]] ||
  die "PX4_SRC=$PX4_SRC is not a PX4 tree (no Makefile / boards/px4/sitl/default.px4board / ROMFS/px4fmu_common)"
case "$PX4_SRC/" in
  "$repo_root"/*) die "PX4_SRC=$PX4_SRC is inside this repository; keep PX4 (code and build) outside $repo_root" ;;
esac

# --- submodules: path and one file that proves it is checked out -----------------------------
missing=()
while read -r path probe; do
  [[ -e "$PX4_SRC/$path/$probe" ]] || missing+=("$path")
done <<'EOF'
src/modules/mavlink/mavlink message_definitions/v1.0/common.xml
src/modules/mavlink/mavlink/pymavlink generator/mavgen.py
src/modules/uxrce_dds_client/Micro-XRCE-DDS-Client CMakeLists.txt
src/lib/events/libevents libs/cpp/parse/parser.h
src/drivers/gps/devices src/gps_helper.h
src/lib/heatshrink/heatshrink heatshrink_decoder.c
EOF
if ((${#missing[@]})); then
  {
    echo "build-px4.sh: submodule(s) missing in $PX4_SRC:"
    for m in "${missing[@]}"; do echo "  $m"; done
    echo "Check each out at the commit 'git -C $PX4_SRC ls-tree HEAD <path>' records"
    echo "(the owner/name is in $PX4_SRC/.gitmodules; pymavlink is nested in the mavlink one)."
  } >&2
  exit 1
fi

# --- Python venv for the code generators (outside the repository) ----------------------------
venv="$PX4_SRC/.venv-sitl"
pkgs=('empy==3.3.4' jinja2 pyyaml kconfiglib pyros-genmsg packaging jsonschema future lxml toml numpy pymavlink)
if [[ ! -x "$venv/bin/python" ]]; then
  echo "== creating venv $venv"
  python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c 'import em, jinja2, yaml, kconfiglib, genmsg, packaging, jsonschema, future, lxml, toml, numpy, pymavlink; assert em.__version__ == "3.3.4"' 2>/dev/null; then
  echo "== installing build Python packages into $venv"
  "$venv/bin/pip" install -q "${pkgs[@]}"
fi
export PATH="$venv/bin:$PATH" VIRTUAL_ENV="$venv"

# --- board config: no gyro FFT (its CMSIS sources are incomplete; SIH does not need it) -------
board="$PX4_SRC/boards/px4/sitl/default.px4board"
if grep -q '^CONFIG_MODULES_GYRO_FFT=y' "$board"; then
  echo "== setting CONFIG_MODULES_GYRO_FFT=n in $board"
  sed -i 's/^CONFIG_MODULES_GYRO_FFT=y/CONFIG_MODULES_GYRO_FFT=n/' "$board"
elif ! grep -q '^CONFIG_MODULES_GYRO_FFT=' "$board"; then
  echo "CONFIG_MODULES_GYRO_FFT=n" >>"$board"
fi

# --- version tag: PX4 derives its version from 'git describe --tags'; a tagless clone of the --
# v1.15.2 release commit would report no version at all (AUTOPILOT_VERSION flight_sw_version 0)
v1152=4817c0618a1286846116e90c6eb8919efaa013cf
if [[ "$(git -C "$PX4_SRC" rev-parse HEAD 2>/dev/null)" == "$v1152" ]] &&
  ! git -C "$PX4_SRC" describe --tags --exact-match HEAD >/dev/null 2>&1; then
  echo "== tagging $v1152 as v1.15.2 (local tag; the clone carries no tags)"
  git -C "$PX4_SRC" tag v1.15.2 "$v1152"
fi

# --- opt-in: the SIH airplane/tailsitter fix (PX4_SIH_FW_FIX=1) --------------------------------
fw_fix=${PX4_SIH_FW_FIX:-0}
if [[ "$fw_fix" == 1 ]]; then
  patch="$repo_root/scripts/sitl/px4-sih-fw-fix.patch"
  [[ -f "$patch" ]] || die "PX4_SIH_FW_FIX=1 but $patch is missing"
  head=$(git -C "$PX4_SRC" rev-parse HEAD 2>/dev/null || echo none)
  [[ "$head" == "$v1152" ]] ||
    die "PX4_SIH_FW_FIX=1: $PX4_SRC is at $head, not v1.15.2 ($v1152); the patch is for v1.15.2 only"
  if git -C "$PX4_SRC" apply --check --reverse "$patch" 2>/dev/null; then
    echo "== SIH fix already applied in $PX4_SRC"
  elif git -C "$PX4_SRC" apply --check "$patch" 2>/dev/null; then
    echo "== applying $patch to $PX4_SRC"
    git -C "$PX4_SRC" apply "$patch"
  else
    die "PX4_SIH_FW_FIX=1: $patch neither applies to nor is applied in $PX4_SRC (local changes to sih.cpp?)"
  fi
elif [[ "$fw_fix" != 0 ]]; then
  die "PX4_SIH_FW_FIX must be 0 or 1, got '$fw_fix'"
fi

# --- Micro-CDR redirect ----------------------------------------------------------------------
MICRO_CDR_GIT=${MICRO_CDR_GIT:-/work/.mirror/eProsima+Micro-CDR/repo}
if [[ -d "$MICRO_CDR_GIT" ]]; then
  export GIT_CONFIG_COUNT=1
  export GIT_CONFIG_KEY_0="url.$MICRO_CDR_GIT.insteadOf"
  export GIT_CONFIG_VALUE_0="https://github.com/eProsima/Micro-CDR.git"
else
  echo "== note: MICRO_CDR_GIT=$MICRO_CDR_GIT absent; the build will clone Micro-CDR from github" >&2
fi

# --- build -----------------------------------------------------------------------------------
export GIT_SUBMODULES_ARE_EVIL=1
build="$PX4_SRC/build/px4_sitl_default"
echo "== make px4_sitl_default in $PX4_SRC"
t0=$(date +%s)
jobs=()
if [[ -n "${PX4_MAKE_JOBS:-}" ]]; then
  [[ "$PX4_MAKE_JOBS" =~ ^[1-9][0-9]*$ ]] || die "PX4_MAKE_JOBS must be a positive integer, got '$PX4_MAKE_JOBS'"
  jobs=("-j$PX4_MAKE_JOBS" "j=$PX4_MAKE_JOBS")  # j=: PX4's Makefile finds -j via 'ps T', not without a tty
fi
make -C "$PX4_SRC" px4_sitl_default "${jobs[@]}"
t1=$(date +%s)
[[ -x "$build/bin/px4" ]] || die "build finished but $build/bin/px4 is missing"

version=$(git -C "$PX4_SRC" describe --exclude 'ext/*' --always --tags --dirty 2>/dev/null || echo unknown)
commit=$(git -C "$PX4_SRC" rev-parse HEAD 2>/dev/null || echo unknown)
echo "== built in $((t1 - t0)) s"
echo "binary:  $build/bin/px4"
echo "version: $version ($commit)"

mkdir -p "$(dirname "$env_file")"
tmp="$env_file.tmp.$$"
if [[ "$fw_fix" == 1 ]]; then
  # keep the unpatched build's lines; replace only the PX4_FW_* ones
  {
    if [[ -f "$env_file" ]]; then grep -v '^PX4_FW_' "$env_file" || true
    else echo "# written by scripts/sitl/build-px4.sh; machine-specific, do not commit"; fi
    echo "PX4_FW_SRC=$PX4_SRC"
    echo "PX4_FW_BUILD=$build"
    echo "PX4_FW_VERSION=$version+px4-sih-fw-fix.patch"
  } >"$tmp"
  mv "$tmp" "$env_file"
  echo "wrote PX4_FW_* to $env_file"
  exit 0
fi
{
  echo "# written by scripts/sitl/build-px4.sh on $(date -u +%Y-%m-%dT%H:%M:%SZ); machine-specific, do not commit"
  echo "PX4_SRC=$PX4_SRC"
  echo "PX4_BUILD=$build"
  echo "PX4_VERSION=$version"
  echo "PX4_COMMIT=$commit"
  # a later PX4_SIH_FW_FIX=1 build's lines survive a rebuild of the plain tree
  if [[ -f "$env_file" ]]; then grep '^PX4_FW_' "$env_file" || true; fi
} >"$tmp"
mv "$tmp" "$env_file"
echo "wrote $env_file"

#!/usr/bin/env bash
# Check scripts/sitl/get-ardupilot.sh and get-px4.sh for real: fetch both trees into a fresh
# folder outside the repository, then check every repository's HEAD against the pins, against
# the commit its parent records and against the tree the notes were measured on; run again
# (nothing may be fetched, SOURCES.txt unchanged); break the tree (a submodule removed, one
# moved to another commit) and run again (completed); point at a base with nothing (exit 1,
# naming the repository, URL and commit). Not part of `make test`: it needs the mirrors (or
# github.com) and ~1 GB of disk. `make sitl-sources-check` runs it.
#
# Then the remote path (what github.com gets: git init + a depth-1 fetch of the commit), against
# a `git daemon` this script starts on 127.0.0.1 serving the base, when the base is a directory:
# every submodule fetched again over git://, and the superproject's expected failure (a served
# mirror that lacks blobs cannot send the commit) checked for a clear error.
#
#   tests/sitl/check-get-sources.sh [--base /work/.mirror] [--work /tmp/getsrc-test] [--port 19418]
#                                   [--ref-ardupilot /work/sitl/ardupilot] [--ref-px4 /work/sitl/px4]
set -euo pipefail

repo_root=$(cd "$(dirname "$0")/../.." && pwd -P)
base=${GIT_BASE:-/work/.mirror}
work=/tmp/getsrc-test
ref_ardupilot=/work/sitl/ardupilot
ref_px4=/work/sitl/px4
port=19418
while (($#)); do
  case "$1" in
    --base) base=$2; shift 2 ;;
    --work) work=$2; shift 2 ;;
    --ref-ardupilot) ref_ardupilot=$2; shift 2 ;;
    --ref-px4) ref_px4=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    *) echo "usage: $0 [--base B] [--work DIR] [--port P] [--ref-ardupilot DIR] [--ref-px4 DIR]" >&2; exit 2 ;;
  esac
done
case "$work/" in "$repo_root"/*) echo "--work $work is inside the repository" >&2; exit 2 ;; esac

passed=0 failed=0
ok() { passed=$((passed + 1)); echo "  ok    $*"; }
bad() { failed=$((failed + 1)); echo "  FAIL  $*"; }
check() { # description, then a command
  local what=$1
  shift
  if "$@"; then ok "$what"; else bad "$what"; fi
}

declare -A pin=(
  [ardupilot]=64a9c7877bcfd358903a0dbbe6c67711fc0838e5
  [px4]=4817c0618a1286846116e90c6eb8919efaa013cf
)
declare -A ref=([ardupilot]=$ref_ardupilot [px4]=$ref_px4)
# the one documented substitute (get-ardupilot.sh): lwip's recorded commit is not upstream
declare -A subst=([ardupilot:modules/lwip]=e29870c15e8bf28eac9c811dd236c474f3f2008f)

run_get() { # which, log name, [options] -> sets took (s) and rc
  local t0=$SECONDS which=$1 log=$2
  shift 2
  (($#)) || set -- --base "$base"
  rc=0
  "$repo_root/scripts/sitl/get-$which.sh" "$@" "$work/$which" >"$work/$log.log" 2>&1 || rc=$?
  took=$((SECONDS - t0))
}

# every repository of the tree, from its SOURCES.txt: HEAD = listed = recorded (or substitute)
# = the reference tree's
check_tree() {
  local which=$1 dest=$work/$1 path url commit note head parent sub rec refhead
  [[ -f "$dest/SOURCES.txt" ]] || { bad "$which: no SOURCES.txt"; return; }
  check "$which: superproject HEAD is the pin ${pin[$which]:0:8}" \
    test "$(git -C "$dest" rev-parse HEAD)" == "${pin[$which]}"
  while IFS=$'\t' read -r path url commit note; do
    [[ "$path" == \#* || -z "$path" ]] && continue
    head=$(git -C "$dest/$path" rev-parse HEAD 2>/dev/null || echo none)
    check "$which: $path HEAD ${head:0:8} is the listed commit (from $url)" test "$head" == "$commit"
    if [[ "$path" != . ]]; then
      parent=$(git -C "$dest/$(dirname "$path")" rev-parse --show-toplevel)
      sub=${dest}/$path
      sub=${sub#"$parent"/}
      rec=$(git -C "$parent" ls-tree HEAD -- "$sub" | awk '{print $3}')
      if [[ -n "${subst[$which:$path]:-}" && "$head" == "${subst[$which:$path]}" ]]; then
        check "$which: $path is the documented substitute (recorded ${rec:0:8}), said so in SOURCES.txt" \
          grep -q SUBSTITUTE <<<"$note"
      else
        check "$which: $path HEAD is what its parent records (${rec:0:8})" test "$head" == "$rec"
      fi
    fi
    if [[ -d "${ref[$which]}" ]]; then
      refhead=$(git -C "${ref[$which]}/$path" rev-parse HEAD 2>/dev/null || echo none)
      check "$which: $path HEAD is the same as ${ref[$which]}/$path" test "$head" == "$refhead"
    fi
  done <"$dest/SOURCES.txt"
  if [[ -d "${ref[$which]}" ]]; then
    # the recorded commits `git submodule status` shows there (first column, '-' = not inited)
    local n=0 m=0 line
    while read -r line; do
      line=${line#[-+ U]}
      rec=${line%% *}
      path=${line#* }
      path=${path%% (*}
      [[ -e "$dest/$path/.git" ]] || continue
      n=$((n + 1))
      [[ "$(git -C "$dest" ls-tree HEAD -- "$path" | awk '{print $3}')" == "$rec" ]] && m=$((m + 1))
    done < <(git -C "${ref[$which]}" submodule status 2>/dev/null)
    check "$which: the $n fetched submodules record what \`git submodule status\` in ${ref[$which]} shows ($m match)" \
      test "$n" -gt 0 -a "$n" == "$m"
  fi
}

mkdir -p "$work"
echo "== base $base, work $work ($(date -u +%FT%TZ))"
for which in ardupilot px4; do
  rm -rf "${work:?}/$which"
  echo "== $which: fresh (t=${SECONDS} s)"
  run_get "$which" "$which-1"
  check "$which: fresh run exits 0 (${took} s)" test "$rc" == 0
  tail -n +"$(grep -n '^== get-' "$work/$which-1.log" | cut -d: -f1)" "$work/$which-1.log" | sed 's/^/        /'
  check_tree "$which"

  echo "== $which: again on the complete tree (t=${SECONDS} s)"
  cp "$work/$which/SOURCES.txt" "$work/$which.sources.before"
  touch -d '2000-01-01' "$work/$which/SOURCES.txt"
  run_get "$which" "$which-2"
  check "$which: second run exits 0 (${took} s)" test "$rc" == 0
  check "$which: second run fetched nothing (only verified)" grep -q '(0 fetched or checked out' "$work/$which-2.log"
  check "$which: second run left SOURCES.txt as it was (not even rewritten)" \
    test "$(stat -c %Y "$work/$which/SOURCES.txt")" == "$(date -d 2000-01-01 +%s)"
  check "$which: SOURCES.txt the same" cmp -s "$work/$which.sources.before" "$work/$which/SOURCES.txt"

  echo "== $which: partial tree, one submodule removed, one at another commit (t=${SECONDS} s)"
  gone=$(awk -F'\t' '!/^#/ && $1 != "." {p=$1} END {print p}' "$work/$which/SOURCES.txt")
  moved=$(awk -F'\t' '!/^#/ && $1 != "." {print $1; exit}' "$work/$which/SOURCES.txt")
  rm -rf "${work:?}/$which/$gone" && mkdir "$work/$which/$gone"
  git -C "$work/$which/$moved" -c advice.detachedHead=false checkout -q HEAD~1
  run_get "$which" "$which-3"
  check "$which: run on the partial tree exits 0 (${took} s)" test "$rc" == 0
  check "$which: it fetched $gone again and checked out $moved (2 repositories)" \
    grep -q '(2 fetched or checked out' "$work/$which-3.log"
  check_tree "$which"
done

echo "== errors: a base with none of the repositories (t=${SECONDS} s)"
mkdir -p "$work/empty-base"
rc=0
"$repo_root/scripts/sitl/get-px4.sh" --base "$work/empty-base" --layout plus "$work/px4-fail" >"$work/fail.log" 2>&1 || rc=$?
check "exit 1 when nothing can be had" test "$rc" == 1
check "the error names the repository, the URLs tried and the commit" \
  grep -q "ERROR: superproject: commit ${pin[px4]} not found; tried: $work/empty-base/Lqs66+PX4-1.15.2/repo: no such directory" "$work/fail.log"
sed 's/^/        /' "$work/fail.log"
rm -rf "${work:?}/px4-fail" "$work/empty-base"

if [[ -d "$base" && -x "$(git --exec-path)/git-daemon" ]]; then
  echo "== remote URLs: git daemon on 127.0.0.1:$port serving $base, depth-1 fetch of each commit (t=${SECONDS} s)"
  git daemon --listen=127.0.0.1 --port="$port" --base-path="$base" --export-all --reuseaddr "$base" \
    >"$work/daemon.log" 2>&1 &
  dpid=$!
  trap 'kill "$dpid" 2>/dev/null || true' EXIT
  for _ in 1 2 3 4 5 6 7 8 9 10; do
    git ls-remote "git://127.0.0.1:$port/PX4+heatshrink/repo" >/dev/null 2>&1 && break
    sleep 0.5
  done
  remote=(--layout "git://127.0.0.1:$port/{owner}+{name}/repo")
  for which in ardupilot px4; do
    # every submodule of the superproject again, but those a served mirror cannot send (its
    # mirror lacks blobs: pymavlink) and their parents (mavlink)
    mapfile -t all < <(awk -F'\t' '!/^#/ && $1 != "." {print $1}' "$work/$which/SOURCES.txt")
    subs=()
    for p in "${all[@]}"; do
      keep=0
      for q in "${all[@]}"; do [[ "$p" == "$q"/* || "$q" == "$p"/* ]] && keep=1; done
      [[ -e "$work/$which/$p/.git/getsrc-missing-blobs" ]] && keep=1
      ((keep)) || subs+=("$p")
    done
    for p in "${subs[@]}"; do rm -rf "${work:?}/$which/$p" && mkdir "$work/$which/$p"; done
    run_get "$which" "$which-remote" "${remote[@]}"
    check "$which: ${#subs[@]} submodules fetched over git:// exit 0 (${took} s)" test "$rc" == 0
    check "$which: those ${#subs[@]} fetched (${subs[*]}), the others verified" \
      grep -q "(${#subs[@]} fetched or checked out, $((${#all[@]} + 1 - ${#subs[@]})) verified)" "$work/$which-remote.log"
    check "$which: every submodule was fetched shallow (depth 1)" \
      test "$(for p in "${subs[@]}"; do git -C "$work/$which/$p" rev-parse --is-shallow-repository; done | sort -u)" == true
    check_tree "$which"
  done
  grep -h -e 'alternative' -e 'SUBSTITUTE' "$work"/*-remote.log | sed 's/^/        /'
  rc=0
  "$repo_root/scripts/sitl/get-px4.sh" "${remote[@]}" "$work/px4-remote-super" >"$work/remote-super.log" 2>&1 || rc=$?
  check "a served mirror that lacks blobs (the PX4 superproject's): exit 1" test "$rc" == 1
  check "... with the URL and the commit in the error" \
    grep -q "ERROR: superproject: commit ${pin[px4]} not found; tried: git://127.0.0.1:$port/Lqs66+PX4-1.15.2/repo: fetch of ${pin[px4]} failed" \
    "$work/remote-super.log"
  grep ERROR "$work/remote-super.log" | cut -c1-400 | sed 's/^/        /'
  rm -rf "${work:?}/px4-remote-super"
  kill "$dpid" 2>/dev/null || true
  trap - EXIT
else
  echo "== remote URLs: skipped (base $base is not a directory, or git-daemon is not installed)"
fi

echo "== done (t=${SECONDS} s)"
echo "$passed passed, $failed failed"
((failed == 0))

# shellcheck shell=bash
# Shared by scripts/sitl/get-ardupilot.sh and get-px4.sh (sourced, not run): assemble a pinned
# source tree -- a superproject at one commit and the submodules a SITL build needs, each at the
# commit the superproject records for it -- from GitHub or from local mirrors.
#
# The caller sets, before gs_main "$@":
#   GS_PROG        its name, for messages
#   GS_COMMIT      the superproject commit (--commit overrides it)
#   GS_SUPER       superproject candidates, "owner/name" one a line, tried in order
#   GS_PROBE       one file that proves the superproject is checked out
#   GS_SUBS        lines "parent sub probe": the submodule <sub> of the repo at <parent> ("." is
#                  the superproject), and one file that proves it is checked out
#   GS_ALTS        lines "from to": where a .gitmodules URL names <from> ("owner" or
#                  "owner/name"), also try <to>, in the order given
#   GS_SUBST       lines "path recorded substitute": when no candidate has the recorded commit,
#                  check out the substitute instead (said loudly, and written to SOURCES.txt)

GS_BASE_DEFAULT=https://github.com

gs_say() { echo "$GS_PROG: $*"; }
gs_warn() { echo "$GS_PROG: WARNING: $*" >&2; }
gs_die() {
  echo "$GS_PROG: ERROR: $*" >&2
  exit 1
}

gs_usage() {
  cat <<EOF
usage: $GS_PROG [options] DEST

Assemble the pinned source tree in DEST (created if missing; re-running on a complete tree only
verifies the commits, a partial one is completed). Writes DEST/SOURCES.txt.

  --base URL       where repositories are (env GIT_BASE; default $GS_BASE_DEFAULT)
  --layout L       how owner/name maps to a URL under the base (env GIT_LAYOUT; default auto):
                     github  {base}/{owner}/{name}.git
                     plus    {base}/{owner}+{name}/repo   (the local mirrors: /work/.mirror)
                     any string with {base} {owner} {name} in it, used as a template
                     auto    plus when the base is a directory holding <owner>+<name>/repo
                             folders, else github
  --commit SHA     another superproject commit (default $GS_COMMIT); the submodules follow
                   what that commit records
  --full           remote URLs: fetch whole histories instead of just the commit (depth 1)
  -h, --help       this text
EOF
}

# --- URLs ------------------------------------------------------------------------------------
gs_template() {
  local base=$1 layout=$2
  case "$layout" in
    github) echo '{base}/{owner}/{name}.git' ;;
    plus) echo '{base}/{owner}+{name}/repo' ;;
    auto)
      if [[ -d "$base" ]] && compgen -G "$base/*+*/repo" >/dev/null; then
        echo '{base}/{owner}+{name}/repo'
      else
        echo '{base}/{owner}/{name}.git'
      fi
      ;;
    *'{owner}'* | *'{name}'*) echo "$layout" ;;
    *) gs_die "--layout $layout: not github, plus, auto or a template with {owner} and {name}" ;;
  esac
}

gs_url() { # owner/name -> URL
  local t=$GS_TEMPLATE owner=${1%%/*} name=${1#*/}
  t=${t//\{base\}/$GS_BASE}
  t=${t//\{owner\}/$owner}
  t=${t//\{name\}/$name}
  echo "$t"
}

gs_is_remote() { [[ "$1" == *://* && "$1" != file://* ]] || [[ "$1" =~ ^[A-Za-z0-9._-]+@[^/]+: ]]; }

# owner/name from a .gitmodules URL (https://github.com/DroneCAN/DSDL.git -> DroneCAN/DSDL)
gs_slug() {
  local u=${1%/}
  u=${u%.git}
  local name=${u##*/}
  u=${u%/*}
  echo "${u##*[/:]}/$name"
}

# the candidates for a .gitmodules slug: itself, then the alternatives GS_ALTS gives, in order
gs_candidates() {
  local slug=$1 from to
  echo "$slug"
  while read -r from to; do
    [[ -n "$from" ]] || continue
    if [[ "$from" == */* ]]; then
      [[ "$slug" == "$from" ]] && echo "$to"
    elif [[ "${slug%%/*}" == "$from" ]]; then
      echo "$to/${slug#*/}"
    fi
  done <<<"$GS_ALTS"
}

# --- one repository --------------------------------------------------------------------------
GS_REPORT=()   # "path<TAB>url<TAB>commit<TAB>note"
GS_FETCHED=0   # repositories cloned or changed by this run

gs_join() { # "a" "b" -> "a | b"
  local out="" x
  for x in "$@"; do out=${out:+$out | }$x; done
  echo "$out"
}

gs_abs() { (cd "$1" && pwd -P); }

# is $1 the top of its own git repository (not a folder inside its parent's)?
gs_is_repo_top() {
  [[ -e "$1/.git" ]] || return 1
  local top
  top=$(git -C "$1" rev-parse --show-toplevel 2>/dev/null) || return 1
  [[ "$(gs_abs "$top")" == "$(gs_abs "$1")" ]]
}

gs_has_commit() { git -C "$1" cat-file -e "$2^{commit}" 2>/dev/null; }

# check out $2 in repo $1, reporting (not failing on) files whose blobs the source lacks
gs_checkout() {
  local dir=$1 commit=$2 url=$3 err gitdir n
  err=$(mktemp)
  if ! git -C "$dir" -c advice.detachedHead=false checkout -q --detach "$commit" 2>"$err"; then
    cat "$err" >&2
    rm -f "$err"
    gs_die "$dir: 'git checkout $commit' failed (source $url); local changes in the way? commit or discard them, or remove $dir"
  fi
  gitdir=$(git -C "$dir" rev-parse --absolute-git-dir)
  grep -v -e 'unable to read sha1 file of' -e '^error: invalid object [0-9]* [0-9a-f]* for ' "$err" >&2 || true
  # the files now absent for want of their blob: this checkout's errors and an earlier run's list
  local f
  {
    sed -n 's/^error: unable to read sha1 file of \(.*\) ([0-9a-f]*)$/\1/p' "$err"
    cat "$gitdir/getsrc-missing-blobs" 2>/dev/null || true
  } | sort -u | while IFS= read -r f; do [[ -e "$dir/$f" ]] || echo "$f"; done >"$err.list"
  mv "$err.list" "$gitdir/getsrc-missing-blobs"
  rm -f "$err"
  n=$(wc -l <"$gitdir/getsrc-missing-blobs")
  if ((n)); then
    gs_warn "$dir: $n file(s) could not be checked out: their blobs are missing from $url" \
      "(clone --no-checkout + checkout used, so the rest is in place); listed in $gitdir/getsrc-missing-blobs"
  else
    rm -f "$gitdir/getsrc-missing-blobs"
  fi
}

# a note for SOURCES.txt from what earlier runs recorded in the repo's git dir
gs_recorded_note() {
  local gitdir note=""
  gitdir=$(git -C "$1" rev-parse --absolute-git-dir)
  [[ -s "$gitdir/getsrc-note" ]] && note=$(cat "$gitdir/getsrc-note")
  if [[ -s "$gitdir/getsrc-missing-blobs" ]]; then
    note="${note:+$note; }$(wc -l <"$gitdir/getsrc-missing-blobs") blob(s) missing at the source, not checked out (.git/getsrc-missing-blobs)"
  fi
  echo "$note"
}

# gs_get DIR LABEL COMMIT SUBSTITUTE PROBE CANDIDATE...
#   make DIR a checkout of COMMIT (or, when no candidate has it, of SUBSTITUTE if non-empty)
gs_get() {
  local dir=$1 label=$2 commit=$3 subst=$4 probe=$5
  shift 5
  local cands=("$@") want head url c tried=() note="" gitdir shown=$label
  [[ "$label" != . ]] || shown="superproject"

  if gs_is_repo_top "$dir"; then
    head=$(git -C "$dir" rev-parse HEAD 2>/dev/null || true)
    url=$(git -C "$dir" remote get-url origin 2>/dev/null || echo '?')
    for want in "$commit" ${subst:+"$subst"}; do
      if [[ "$head" == "$want" && -e "$dir/$probe" ]]; then
        gs_say "$shown: verified at $want ($url)"
        GS_REPORT+=("$label	$url	$want	$(gs_recorded_note "$dir")")
        return 0
      fi
    done
    # at the commit, but files are gone (an interrupted checkout, say): restore the deleted ones
    # (not those whose blobs the source lacks; local edits are left alone)
    for want in "$commit" ${subst:+"$subst"}; do
      if [[ "$head" == "$want" ]]; then
        local gitdir gone
        gitdir=$(git -C "$dir" rev-parse --absolute-git-dir)
        gone=$(git -C "$dir" ls-files -d | grep -vxF -f <(cat "$gitdir/getsrc-missing-blobs" 2>/dev/null; echo /) || true)
        if [[ -n "$gone" ]]; then
          gs_say "$shown: at $want but $(wc -l <<<"$gone") tracked file(s) deleted: restoring them"
          git -C "$dir" checkout HEAD --pathspec-from-file=- <<<"$gone" ||
            gs_die "$shown: could not restore the deleted files of $dir at $want (source $url)"
          GS_FETCHED=$((GS_FETCHED + 1))
          gs_get_done "$dir" "$label" "$want" "$url" "$(gs_recorded_note "$dir")" "$probe"
          return 0
        fi
      fi
    done
    # a repository that is there but not at the commit: check it out
    for want in "$commit" ${subst:+"$subst"}; do
      if gs_has_commit "$dir" "$want"; then
        gs_say "$shown: present at ${head:-no commit}, checking out $want"
        # (git checkout itself refuses to overwrite local changes: then gs_checkout stops)
        gs_checkout "$dir" "$want" "$url"
        GS_FETCHED=$((GS_FETCHED + 1))
        gs_get_done "$dir" "$label" "$want" "$url" "$(gs_recorded_note "$dir")" "$probe"
        return 0
      fi
    done
    gs_die "$shown: $dir is a git repository at ${head:-no commit} and lacks $commit${subst:+ (and $subst)}; remove it to fetch it again"
  fi
  if [[ -e "$dir" && -n "$(ls -A "$dir" 2>/dev/null)" ]]; then
    gs_die "$shown: $dir exists, is not empty and is not a git checkout; move it away (wanted $commit)"
  fi

  for want in "$commit" ${subst:+"$subst"}; do
    for c in "${cands[@]}"; do
      url=$(gs_url "$c")
      if gs_try_clone "$dir" "$url" "$want"; then
        if [[ "$c" != "${cands[0]}" ]]; then
          note="used the alternative $c; tried first: $(gs_join "${tried[@]}")"
        fi
        if [[ "$want" != "$commit" ]]; then
          note="${note:+$note; }SUBSTITUTE: the recorded $commit is in none of the sources; checked out $want"
          gs_warn "$shown: the recorded commit $commit is in none of: $(gs_join "${tried[@]}"); checked out the documented substitute $want from $url"
        fi
        if [[ -n "$note" ]]; then
          gs_say "$shown: $note"
          gitdir=$(git -C "$dir" rev-parse --absolute-git-dir)
          echo "$note" >"$gitdir/getsrc-note"
        fi
        gs_checkout "$dir" "$want" "$url"
        GS_FETCHED=$((GS_FETCHED + 1))
        gs_get_done "$dir" "$label" "$want" "$url" "$(gs_recorded_note "$dir")" "$probe"
        return 0
      fi
      tried+=("$url: $GS_WHY")
    done
  done
  gs_die "$shown: commit $commit${subst:+ (nor the substitute $subst)} not found; tried: $(gs_join "${tried[@]}")"
}

gs_get_done() { # dir label commit url note probe
  local head shown=$2
  [[ "$2" != . ]] || shown="superproject"
  head=$(git -C "$1" rev-parse HEAD)
  [[ "$head" == "$3" ]] || gs_die "$shown: $1 is at $head after the checkout, not $3 (source $4)"
  [[ -e "$1/$6" ]] || gs_die "$shown: $1 is at $3 but $6 is missing (source $4)"
  gs_say "$shown: $3 from $4"
  GS_REPORT+=("$2	$4	$3	$5")
}

# clone URL into DIR without a checkout, holding COMMIT; sets GS_WHY on failure
GS_WHY=""
gs_try_clone() {
  local dir=$1 url=$2 commit=$3 log
  GS_WHY=""
  if ! gs_is_remote "$url"; then
    local path=${url#file://}
    if [[ ! -d "$path" ]]; then GS_WHY="no such directory"; return 1; fi
    if ! gs_has_commit "$path" "$commit"; then GS_WHY="has no commit $commit"; return 1; fi
    log=$(mktemp)
    # a local path: git hard-links the objects; --no-checkout because a mirror that lacks a few
    # blobs makes a plain clone fail at its checkout
    if ! git clone -q --no-checkout "$path" "$dir" 2>"$log"; then
      GS_WHY="clone failed: $(tr '\n' ' ' <"$log")"
      rm -f "$log"
      return 1
    fi
    rm -f "$log"
    return 0
  fi
  log=$(mktemp)
  mkdir -p "$dir"
  git init -q "$dir" && git -C "$dir" remote add origin "$url"
  if [[ "${GS_FULL:-0}" == 1 ]]; then
    gs_say "fetching the whole history of $url"
    git -C "$dir" fetch -q --tags origin '+refs/heads/*:refs/remotes/origin/*' 2>"$log" || true
  else
    git -C "$dir" fetch -q --depth 1 origin "$commit" 2>"$log" || true
  fi
  if gs_has_commit "$dir" "$commit"; then
    rm -f "$log"
    return 0
  fi
  GS_WHY="fetch of $commit failed: $(tail -n 2 "$log" | tr '\n' ' ')"
  if grep -q -e 'early EOF' -e 'index-pack' "$log"; then
    GS_WHY="$GS_WHY(the server could not pack it: a mirror that lacks blobs? as a local directory it can be cloned: --base DIR)"
  fi
  rm -f "$log"
  rm -rf "$dir"
  mkdir -p "$dir" # the superproject's checkout made it; leave it as it was
  return 1
}

# the .gitmodules entry of path $2 in repo $1: prints "name url"
gs_gitmodule() {
  local key name
  key=$(git config -f "$1/.gitmodules" --get-regexp '^submodule\..*\.path$' 2>/dev/null |
    awk -v p="$2" '$2 == p {print $1; exit}')
  [[ -n "$key" ]] || return 1
  name=${key#submodule.}
  name=${name%.path}
  echo "$name $(git config -f "$1/.gitmodules" --get "submodule.$name.url")"
}

# --- the whole tree --------------------------------------------------------------------------
gs_main() {
  local dest="" commit=$GS_COMMIT
  GS_BASE=${GIT_BASE:-$GS_BASE_DEFAULT}
  local layout=${GIT_LAYOUT:-auto}
  GS_FULL=${GETSRC_FULL:-0}
  while (($#)); do
    case "$1" in
      --base) GS_BASE=${2:?--base needs a URL}; shift 2 ;;
      --base=*) GS_BASE=${1#*=}; shift ;;
      --layout) layout=${2:?--layout needs a value}; shift 2 ;;
      --layout=*) layout=${1#*=}; shift ;;
      --commit) commit=${2:?--commit needs a SHA}; shift 2 ;;
      --commit=*) commit=${1#*=}; shift ;;
      --full) GS_FULL=1; shift ;;
      -h | --help) gs_usage; exit 0 ;;
      -*) gs_usage >&2; gs_die "unknown option $1" ;;
      *) [[ -z "$dest" ]] || gs_die "one DEST only (got $dest and $1)"; dest=$1; shift ;;
    esac
  done
  [[ -n "$dest" ]] || { gs_usage >&2; gs_die "no DEST given"; }
  [[ "$commit" =~ ^[0-9a-f]{40}$ ]] || gs_die "--commit $commit: give a full 40-hex commit"
  command -v git >/dev/null || gs_die "git not found (Debian: apt-get install -y git)"
  GS_BASE=${GS_BASE%/}
  GS_TEMPLATE=$(gs_template "$GS_BASE" "$layout")

  local repo_root
  repo_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd -P)
  dest=$(realpath -m -- "$dest")
  case "$dest/" in
    "$repo_root"/*) gs_die "DEST $dest is inside this repository; keep the sources outside $repo_root" ;;
  esac
  mkdir -p "$(dirname "$dest")"
  gs_say "DEST $dest; sources $GS_TEMPLATE with base $GS_BASE"
  local t0=$SECONDS

  local supers=()
  mapfile -t supers <<<"$GS_SUPER"
  gs_get "$dest" . "$commit" "" "$GS_PROBE" "${supers[@]}"

  local parent sub probe pdir name url rec subst from r s cands line
  while read -r parent sub probe; do
    [[ -n "$parent" ]] || continue
    pdir=$dest/$parent
    [[ "$parent" == . ]] && pdir=$dest
    local label=${parent#.}
    label=${label:+$label/}$sub
    line=$(gs_gitmodule "$pdir" "$sub") ||
      gs_die "$label: no entry for $sub in $pdir/.gitmodules (at $(git -C "$pdir" rev-parse HEAD))"
    name=${line%% *}
    url=${line#* }
    rec=$(git -C "$pdir" ls-tree HEAD -- "$sub" | awk '$2 == "commit" {print $3}')
    [[ -n "$rec" ]] || gs_die "$label: $pdir at $(git -C "$pdir" rev-parse HEAD) records no submodule commit at $sub"
    subst=""
    while read -r from r s; do
      [[ "$from" == "$label" && "$r" == "$rec" ]] && subst=$s
    done <<<"$GS_SUBST"
    mapfile -t cands < <(gs_candidates "$(gs_slug "$url")")
    gs_get "$pdir/$sub" "$label" "$rec" "$subst" "$probe" "${cands[@]}"
    # registered like `git submodule init` would, with the URL used, so `git submodule status`
    # in the tree tells the truth ('+' where a substitute is checked out)
    git -C "$pdir" config "submodule.$name.url" "$(git -C "$pdir/$sub" remote get-url origin)"
    git -C "$pdir" config "submodule.$name.active" true
  done <<<"$GS_SUBS"

  # --- say what was fetched ----------------------------------------------------------------
  local out tmp
  out=$dest/SOURCES.txt
  tmp=$(mktemp)
  {
    echo "# written by $GS_PROG (gcs-alloc scripts/sitl): path, URL used, commit, note"
    for line in "${GS_REPORT[@]}"; do echo "$line"; done
  } >"$tmp"
  if cmp -s "$tmp" "$out"; then rm -f "$tmp"; else mv "$tmp" "$out"; fi
  # keep `git status` of the superproject clean of it
  local exclude
  exclude=$(git -C "$dest" rev-parse --absolute-git-dir)/info/exclude
  if ! grep -qx '/SOURCES.txt' "$exclude" 2>/dev/null; then
    mkdir -p "$(dirname "$exclude")"
    echo '/SOURCES.txt' >>"$exclude"
  fi
  echo
  echo "== $GS_PROG: $((${#GS_REPORT[@]})) repositories in $dest ($GS_FETCHED fetched or checked out, $((${#GS_REPORT[@]} - GS_FETCHED)) verified), $((SECONDS - t0)) s:"
  for line in "${GS_REPORT[@]}"; do
    IFS=$'\t' read -r r url s name <<<"$line"
    printf '%-44s %-62s %s%s\n' "$r" "$url" "$s" "${name:+  [$name]}"
  done
  echo "== listed in $out"
}

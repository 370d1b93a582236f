#!/usr/bin/env bash
# One-shot, idempotent set-up of a Debian 12 machine for fedv2g:
#   1. Debian packages: Ipopt library, AMPL Solver Library, BLAS/LAPACK,
#      compiler (and docker-compose when available);
#   2. the `ipopt` executable Pyomo runs (/usr/local/bin/ipopt, built by
#      deploy/build_ipopt.sh because Debian 12 ships Ipopt as a library only);
#   3. the project virtualenv .venv at the repo root, with `pip install -e ".[dev]"` (FEDV2G_EXTRAS
#      picks the extras, e.g. opf for the compose image; empty: none) in one resolve, and a start-up file with which
#      `.venv/bin/flwr` finds Flower's own executables without an activated venv;
#   4. a check that Pyomo's SolverFactory('ipopt') is available from .venv (where the extras hold Pyomo).
# Each step is skipped when already done, so a re-run takes seconds.
#
# Logs of apt/pip/compiler go to $FEDV2G_SETUP_LOG (default /tmp/fedv2g-setup.log);
# the tail is shown when a step fails.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"

LOG="${FEDV2G_SETUP_LOG:-/tmp/fedv2g-setup.log}"
: > "$LOG"
IPOPT_BIN=/usr/local/bin/ipopt
VENV="$REPO/.venv"
STAMP="$VENV/.fedv2g-installed"
APT_PKGS=(coinor-libipopt-dev libamplsolver-dev liblapack-dev libblas-dev g++ dpkg-dev)
OPTIONAL_PKGS=(docker-compose)   # used by tests to validate compose files; not fatal
PYTHON="${PYTHON:-python3}"
T0=$SECONDS

step() { echo "==> $*"; }
note() { echo "    $*"; }
die()  { echo "setup: ERROR: $*" >&2; exit 1; }

# Run a command with its output going to $LOG; on failure show the log's tail.
logged() {
    echo "+ $*" >> "$LOG"
    if ! "$@" >> "$LOG" 2>&1; then
        echo "setup: command failed: $*" >&2
        echo "------ last lines of $LOG ------" >&2
        tail -n 40 "$LOG" >&2
        echo "--------------------------------" >&2
        return 1
    fi
}

pkg_installed() {
    [[ "$(dpkg-query -W -f='${db:Status-Status}' "$1" 2>/dev/null || true)" == installed ]]
}

# Root, or sudo, for apt and for writing /usr/local/bin.
SUDO=()
have_root() {
    if [[ $EUID -eq 0 ]]; then
        SUDO=()
    elif command -v sudo >/dev/null && { sudo -n true 2>/dev/null || { [[ -t 0 ]] && sudo -v; }; }; then
        SUDO=(sudo)
    else
        return 1
    fi
}

apt_by_hand() {
    echo "setup: cannot install Debian packages ($1)." >&2
    echo "       Install them by hand, then re-run this script:" >&2
    echo "         sudo apt-get update && sudo apt-get install -y ${*:2}" >&2
    exit 1
}

# --- 1. Debian packages ------------------------------------------------------
step "Debian packages"
command -v dpkg-query >/dev/null || die "dpkg-query not found: this script targets Debian 12"

# A python3 able to make a venv: on a bare Debian that needs python3 + python3-venv.
if ! command -v "$PYTHON" >/dev/null || ! "$PYTHON" -c 'import venv, ensurepip' 2>/dev/null; then
    APT_PKGS+=(python3 python3-venv)
fi

missing=()
for p in "${APT_PKGS[@]}"; do pkg_installed "$p" || missing+=("$p"); done
missing_opt=()
for p in "${OPTIONAL_PKGS[@]}"; do pkg_installed "$p" || missing_opt+=("$p"); done

APT_GET=(env DEBIAN_FRONTEND=noninteractive apt-get -q -y -o DPkg::Lock::Timeout=300)
if ((${#missing[@]})); then
    note "installing: ${missing[*]} (log: $LOG)"
    command -v apt-get >/dev/null || apt_by_hand "apt-get not found" "${missing[@]}" "${missing_opt[@]}"
    have_root || apt_by_hand "not root and no usable sudo" "${missing[@]}" "${missing_opt[@]}"
    logged "${SUDO[@]}" "${APT_GET[@]}" update \
        || apt_by_hand "apt-get update failed" "${missing[@]}" "${missing_opt[@]}"
    logged "${SUDO[@]}" "${APT_GET[@]}" install --no-install-recommends "${missing[@]}" \
        || apt_by_hand "apt-get install failed" "${missing[@]}" "${missing_opt[@]}"
else
    note "all present: ${APT_PKGS[*]}"
fi
for p in "${missing_opt[@]}"; do
    # Only try when apt knows the package (no apt-get update just for this).
    # (policy text captured first: `apt-cache | grep -q` can fail under pipefail via SIGPIPE)
    policy="$(apt-cache policy "$p" 2>/dev/null || true)"
    if [[ "$policy" =~ Candidate:\ [0-9] ]] && have_root \
        && logged "${SUDO[@]}" "${APT_GET[@]}" install --no-install-recommends "$p"; then
        note "installed optional $p"
    else
        note "WARNING: optional package $p not installed (unavailable or apt failed); continuing"
    fi
done

# --- 2. ipopt executable -----------------------------------------------------
step "Ipopt executable ($IPOPT_BIN)"
if "$IPOPT_BIN" -v >/dev/null 2>&1; then
    note "present: $("$IPOPT_BIN" -v 2>&1 | head -n1)"
else
    have_root || die "building $IPOPT_BIN needs root or sudo: run '$REPO/deploy/build_ipopt.sh' as root"
    note "building from Debian's coinor-ipopt source (log: $LOG)"
    logged "${SUDO[@]}" bash "$REPO/deploy/build_ipopt.sh" "$IPOPT_BIN" \
        || die "Ipopt build failed (see $LOG)"
    "$IPOPT_BIN" -v >/dev/null 2>&1 || die "$IPOPT_BIN was installed but 'ipopt -v' fails"
    note "built: $("$IPOPT_BIN" -v 2>&1 | head -n1)"
fi

# --- 3. virtualenv + project -------------------------------------------------
step "virtualenv $VENV"
if [[ -x "$VENV/bin/python" ]] && "$VENV/bin/python" -c 'import sys' 2>/dev/null; then
    note "present: $("$VENV/bin/python" -V 2>&1)"
else
    command -v "$PYTHON" >/dev/null || die "$PYTHON not found"
    "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
        || die "$PYTHON is $("$PYTHON" -V 2>&1); fedv2g needs Python >= 3.11"
    [[ -e "$VENV" ]] && { note "existing $VENV is broken: recreating"; rm -rf "$VENV"; }
    logged "$PYTHON" -m venv "$VENV" || die "could not create $VENV"
    note "created with $("$VENV/bin/python" -V 2>&1)"
fi

# FEDV2G_EXTRAS: the project's extras to install (default dev: tests and benchmark peers; empty: none).
EXTRAS="${FEDV2G_EXTRAS-dev}"
SPEC="."
[[ -n $EXTRAS ]] && SPEC=".[$EXTRAS]"
step "project install (pip install -e \"$SPEC\")"
if [[ -f "$STAMP" && ! pyproject.toml -nt "$STAMP" ]] \
    && "$VENV/bin/python" -c 'import importlib.metadata as m; m.version("fedv2g")' 2>/dev/null; then
    note "up to date (stamp $STAMP newer than pyproject.toml)"
else
    rm -f "$STAMP"
    note "upgrading pip, then one resolve for the project${EXTRAS:+ and its $EXTRAS extras} (log: $LOG)"
    logged "$VENV/bin/python" -m pip install --upgrade pip || die "pip upgrade failed"
    logged "$VENV/bin/python" -m pip install -e "$SPEC" || die "pip install -e \"$SPEC\" failed"
    touch "$STAMP"
    note "installed"
fi

# Flower's CLI starts its local SuperLink, and that SuperLink its SuperExec, by name from PATH, and
# by default installs each run's dependencies afresh with `uv sync` (a CUDA torch of several GB).
# This start-up line lets `.venv/bin/flwr run .` find its own executables without an activated venv,
# and makes the Simulation Engine use the packages of this venv; a value the user set stays.
step "Flower's executables for .venv/bin/flwr"
SITE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
cat > "$SITE/fedv2g-flower-env.pth" <<'EOF'
import os, sys; _b = os.path.dirname(sys.executable); _p = os.environ.get("PATH", ""); _b in _p.split(os.pathsep) or os.environ.__setitem__("PATH", _b + os.pathsep + _p); os.environ.setdefault("FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION", "1")
EOF
note "wrote $SITE/fedv2g-flower-env.pth"

# --- 4. verify ---------------------------------------------------------------
step "verify Pyomo sees ipopt"
case ":$PATH:" in *":$(dirname "$IPOPT_BIN"):"*) ;; *) export PATH="$(dirname "$IPOPT_BIN"):$PATH" ;; esac
if "$VENV/bin/python" -c "import pyomo" 2>/dev/null; then
    "$VENV/bin/python" -c "import pyomo.environ as pe; assert pe.SolverFactory('ipopt').available()" \
        || die "Pyomo's SolverFactory('ipopt').available() is False (is $(dirname "$IPOPT_BIN") on PATH?)"
else
    note "no Pyomo (FEDV2G_EXTRAS without opf): --solver ipopt is not available in this venv"
fi

versions="$("$VENV/bin/python" - <<'EOF'
import importlib.metadata as m
def version(p):
    try:
        return m.version(p)
    except m.PackageNotFoundError:
        return "absent"
print(" ".join(f"{p} {version(p)}" for p in ("fedv2g", "pyomo", "flwr", "torch")))
EOF
)"
echo "setup OK in $((SECONDS - T0))s: $("$IPOPT_BIN" -v 2>&1 | head -n1) at $IPOPT_BIN; .venv $("$VENV/bin/python" -V 2>&1 | cut -d' ' -f2): $versions"

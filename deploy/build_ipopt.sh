#!/usr/bin/env bash
# Build the `ipopt` AMPL executable against Debian's Ipopt library.
#
# Debian 12 ships Ipopt (coinor-libipopt-dev) as a library only, with no
# `ipopt` executable, which is what Pyomo's SolverFactory('ipopt') runs.  The
# AMPL driver sources (ampl_ipopt.cpp, AmplTNLP.cpp) come with Debian's source
# package coinor-ipopt; we fetch it with a private deb-src list (the system's
# apt configuration and package lists are left untouched), compile the driver
# against -lipopt -lamplsolver and install it.
#
# Needs root (or run through sudo) to write the install prefix.
# Build dependencies: coinor-libipopt-dev libamplsolver-dev liblapack-dev
# libblas-dev g++ dpkg-dev (deploy/setup.sh installs them).
#
# Usage: build_ipopt.sh [DEST]     (DEST defaults to /usr/local/bin/ipopt)
set -euo pipefail

DEST="${1:-/usr/local/bin/ipopt}"
SRC_PKG="coinor-ipopt"

die() { echo "build_ipopt: $*" >&2; exit 1; }

for f in /usr/include/coin/IpIpoptApplication.hpp /usr/include/ampl-netlib-solvers/asl.h; do
    [[ -e "$f" ]] || die "missing $f (install coinor-libipopt-dev libamplsolver-dev)"
done
command -v g++ >/dev/null || die "g++ not found (install g++)"
command -v apt-get >/dev/null || die "apt-get not found"

. /etc/os-release
CODENAME="${VERSION_CODENAME:-bookworm}"

# Mirror in use: the first enabled `deb` entry for the machine's own suite,
# from sources.list / *.list (one-line format) or *.sources (deb822).
find_mirror() {
    local f
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [[ -r "$f" ]] || continue
        awk -v s="$CODENAME" '
            $1 == "deb" {
                i = 2
                if ($i ~ /^\[/) { while ($i !~ /\]$/) i++; i++ }
                if ($(i + 1) == s) { print $i; exit }
            }' "$f"
    done
    for f in /etc/apt/sources.list.d/*.sources; do
        [[ -r "$f" ]] || continue
        awk -v s="$CODENAME" '
            function flush() {
                if (types ~ /(^| )deb( |$)/ && (" " suites " ") ~ (" " s " ") && enabled != "no" && uris != "") {
                    split(uris, u, " "); print u[1]; found = 1
                }
                types = suites = uris = ""; enabled = "yes"
            }
            BEGIN { enabled = "yes" }
            /^[ \t]*#/ { next }
            /^[ \t]*$/ { flush(); if (found) exit; next }
            {
                key = tolower($1); sub(/:$/, "", key); $1 = ""; sub(/^ +/, "")
                if (key == "types") types = $0
                else if (key == "suites") suites = $0
                else if (key == "uris") uris = $0
                else if (key == "enabled") enabled = tolower($0)
            }
            END { if (!found) flush() }' "$f"
    done
}
MIRROR="$(find_mirror | head -n1)"
MIRROR="${MIRROR:-http://deb.debian.org/debian}"

WORK="$(mktemp -d /tmp/fedv2g-ipopt-build.XXXXXX)"
trap 'rm -rf "$WORK"' EXIT
chmod 755 "$WORK"

# Private apt state: our own sources list and lists dir, so nothing in
# /etc/apt or /var/lib/apt/lists is changed (an `apt-get update` on a reduced
# source list would otherwise drop the system's package indexes).
mkdir -p "$WORK/lists/partial" "$WORK/src"
SIGNED=""
[[ -r /usr/share/keyrings/debian-archive-keyring.gpg ]] \
    && SIGNED="[signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] "
echo "deb-src ${SIGNED}${MIRROR} ${CODENAME} main" > "$WORK/sources.list"
APT_OPTS=(
    -o "Dir::Etc::sourcelist=$WORK/sources.list"
    -o "Dir::Etc::sourceparts=-"
    -o "Dir::State::Lists=$WORK/lists"
    -o "APT::Get::List-Cleanup=0"
    -o "APT::Sandbox::User=root"
)

echo "build_ipopt: fetching $SRC_PKG source from $MIRROR ($CODENAME)"
apt-get "${APT_OPTS[@]}" -q update \
    || die "apt-get update of the deb-src list failed (mirror $MIRROR)"
( cd "$WORK/src" && apt-get "${APT_OPTS[@]}" -q source --download-only "$SRC_PKG" ) \
    || die "apt-get source --download-only $SRC_PKG failed"

ORIG="$(ls "$WORK"/src/${SRC_PKG}_*.orig.tar.* 2>/dev/null | head -n1 || true)"
[[ -n "$ORIG" ]] || die "no ${SRC_PKG} orig tarball was downloaded"
tar -xf "$ORIG" -C "$WORK/src"
AMPL_DIR="$(find "$WORK/src" -type d -path '*/src/Apps/AmplSolver' | head -n1)"
[[ -n "$AMPL_DIR" && -f "$AMPL_DIR/ampl_ipopt.cpp" && -f "$AMPL_DIR/AmplTNLP.cpp" ]] \
    || die "AMPL driver sources not found in $(basename "$ORIG")"
IPOPT_SRC="$(cd "$AMPL_DIR/../.." && pwd)"   # .../Ipopt/src

MULTIARCH="$(dpkg-architecture -qDEB_HOST_MULTIARCH 2>/dev/null || gcc -print-multiarch 2>/dev/null || true)"
LIBDIR_OPT=()
[[ -n "$MULTIARCH" ]] && LIBDIR_OPT=(-L"/usr/lib/$MULTIARCH")

echo "build_ipopt: compiling AMPL driver"
g++ -O2 -o "$WORK/ipopt" \
    -DHAVE_CSTDDEF -DHAVE_CSTRING -DHAVE_CSTDIO -DHAVE_CMATH \
    -I/usr/include/coin \
    -I"$IPOPT_SRC/LinAlg" -I"$IPOPT_SRC/LinAlg/TMatrices" -I"$IPOPT_SRC/Common" \
    -I"$AMPL_DIR" \
    -I/usr/include/ampl-netlib-solvers \
    "$AMPL_DIR/ampl_ipopt.cpp" "$AMPL_DIR/AmplTNLP.cpp" \
    "${LIBDIR_OPT[@]}" -lipopt -lamplsolver -ldl

"$WORK/ipopt" -v >/dev/null 2>&1 || die "built binary does not run (ipopt -v failed)"
install -D -m 0755 "$WORK/ipopt" "$DEST"
echo "build_ipopt: installed $DEST: $("$DEST" -v 2>&1 | head -n1)"

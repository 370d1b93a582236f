# One image for every service of docker-compose.yml (grid service, SuperLink, ServerApp's SuperExec,
# SuperNodes with their ClientApps, the run submitter). Build context: the repository root.
#   docker compose build        (or: docker build -f deploy/Dockerfile -t fedv2g:local .)
# Two stages: `build` compiles the `ipopt` executable and makes the virtualenv (compiler and -dev
# packages stay there); the final image holds Ipopt's runtime libraries, the executable, the
# virtualenv and the code.
#
# Build arguments (defaults: what a user online wants):
#   BASE          a Debian 12 image with python3 >= 3.11 and venv; without registry access, make one
#                 from Debian's packages with deploy/make-base-image.sh
#   TORCH_SOURCE  pip's options for the CPU torch wheel (default: PyTorch's CPU index; offline, e.g.
#                 "--find-links /wheels" with that folder mounted into the build)
#   PIP_CERT, PIP_FIND_LINKS, PIP_INDEX_URL, PIP_EXTRA_INDEX_URL   pip's own settings, for a mirror
ARG BASE=python:3.11-slim-bookworm

FROM ${BASE} AS build
ARG TORCH_SOURCE="--index-url https://download.pytorch.org/whl/cpu"
ARG PIP_CERT=""
ARG PIP_FIND_LINKS=""
ARG PIP_INDEX_URL=""
ARG PIP_EXTRA_INDEX_URL=""
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_DEFAULT_TIMEOUT=180
WORKDIR /app
# Only what the dependencies depend on, so that a change of the code or the README rebuilds none of them
# (pyproject names README.md as the readme: an empty one stands in for it here).
COPY pyproject.toml ./
COPY deploy/setup.sh deploy/build_ipopt.sh deploy/
# deploy/setup.sh does here what it does on a Debian 12 machine: Debian's Ipopt and ASL packages, the
# `ipopt` executable (deploy/build_ipopt.sh), .venv with the project and its `opf` extra (Pyomo) in
# one resolve (the tests, benchmark peers and Ray stay out: the stack runs real SuperNodes), and the
# check that Pyomo finds ipopt. CPU torch goes into
# .venv first (the version pyproject pins), so that resolve keeps it. setup.sh's optional
# docker-compose (a dev-machine test tool) is pinned out. Empty pip settings are dropped.
RUN for v in PIP_CERT PIP_FIND_LINKS PIP_INDEX_URL PIP_EXTRA_INDEX_URL; do [ -n "$(printenv $v)" ] || unset $v; done \
 && touch README.md \
 && printf 'Package: docker-compose\nPin: release *\nPin-Priority: -1\n' \
        > /etc/apt/preferences.d/fedv2g-no-docker-compose \
 && torch="$(grep -o '"torch==[^"]*"' pyproject.toml | tr -d '"')" && test -n "$torch" \
 && python3 -m venv /app/.venv \
 && /app/.venv/bin/pip install $TORCH_SOURCE "$torch" \
 && FEDV2G_EXTRAS=opf bash deploy/setup.sh \
 && rm -rf /tmp/*

FROM ${BASE}
# Ipopt's and ASL's shared libraries (what the built executable links), without their -dev packages.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends coinor-libipopt1v5 libamplsolver0 \
 && apt-get clean && rm -rf /var/lib/apt/lists/*
COPY --from=build /usr/local/bin/ipopt /usr/local/bin/ipopt
COPY --from=build /app/.venv /app/.venv
WORKDIR /app
COPY . .
ENV FLWR_TELEMETRY_ENABLED=0 \
    FLWR_DISABLE_UPDATE_CHECK=1 \
    FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/app/.venv/bin:$PATH \
    PYTHONPATH=/app \
    FLWR_HOME=/var/lib/fedv2g/flwr
RUN mkdir -p /var/lib/fedv2g \
 && fedv2g --help > /dev/null \
 && python -c "import pyomo.environ as pe; assert pe.SolverFactory('ipopt').available()" \
 && fedv2g grid solve --solver ipopt > /dev/null
CMD ["fedv2g", "--help"]

# One image for every service of docker-compose.yml (grid service, SuperLink with its ServerApp,
# SuperNodes with their ClientApps, the run submitter). Build context: the repository root.
#   docker compose build        (or: docker build -f deploy/Dockerfile -t fedv2g:local .)
FROM python:3.11-slim-bookworm

ENV FLWR_TELEMETRY_ENABLED=0 \
    FLWR_DISABLE_UPDATE_CHECK=1 \
    FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
# The package index's Linux torch wheel is CUDA's (GBs); the run needs only the CPU build.
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
WORKDIR /app

# Dependencies first, so that a code change rebuilds only the layers after `COPY . .`.
COPY pyproject.toml README.md ./
COPY deploy/setup.sh deploy/build_ipopt.sh deploy/
# deploy/setup.sh does what it does on a Debian 12 machine: Debian's Ipopt and ASL packages, the
# `ipopt` executable (deploy/build_ipopt.sh), .venv with the project in one resolve, and the check
# that Pyomo finds ipopt. CPU torch goes into .venv first (the version pyproject pins), so that
# resolve keeps it. setup.sh's optional docker-compose (a dev-machine test tool) is pinned out.
RUN printf 'Package: docker-compose\nPin: release *\nPin-Priority: -1\n' \
        > /etc/apt/preferences.d/fedv2g-no-docker-compose \
 && torch="$(grep -o '"torch==[^"]*"' pyproject.toml | tr -d '"')" && test -n "$torch" \
 && python -m venv /app/.venv \
 && /app/.venv/bin/pip install --index-url "$TORCH_INDEX_URL" "$torch" \
 && bash deploy/setup.sh \
 && apt-get clean && rm -rf /var/lib/apt/lists/* /tmp/*

COPY . .
ENV PATH=/app/.venv/bin:$PATH \
    PYTHONPATH=/app \
    FLWR_HOME=/var/lib/fedv2g/flwr
RUN mkdir -p /var/lib/fedv2g \
 && fedv2g --help > /dev/null \
 && python -c "import pyomo.environ as pe; assert pe.SolverFactory('ipopt').available()"
CMD ["fedv2g", "--help"]

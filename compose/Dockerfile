# The musclemon image: one image, every service (`musclemon <service>`); build from the repository root:
#   docker build -f compose/Dockerfile -t musclemon:0.1 .
# (compose/compose.yaml builds it for you). python:3.11-slim and `pip install .`, nothing else.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
COPY shared ./shared
COPY services ./services
# One image for every service of the compose file: each folder is its own distribution (docs/adr/0100).
RUN pip install "./shared[operations]" ./services/acquisition ./services/estimator ./services/logger \
        ./services/viewer ./services/replay && rm -rf /src

# The example setup each simulated bed starts from (a real bed host keeps its own, measured one).
COPY examples/bed.toml /usr/share/musclemon/bed.toml

# No service needs root: one system user owns the data, run and PKI folders (named volumes inherit it).
RUN useradd --system --uid 10001 --home-dir /var/lib/musclemon --create-home musclemon \
    && mkdir -p /etc/musclemon/pki /run/musclemon /var/lib/musclemon/mcap \
    && chown -R musclemon:musclemon /etc/musclemon /run/musclemon /var/lib/musclemon
USER musclemon
WORKDIR /var/lib/musclemon

CMD ["musclemon", "--help"]

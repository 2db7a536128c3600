# rpic_can service image. The container needs the host's CAN link:
#   podman run --network host IMAGE                       (reads /etc/rpic-can/rpic-can.toml)
#   docker run --network host -v /etc/rpic-can:/etc/rpic-can:ro IMAGE
# --network host is required: a CAN interface lives in the host's network namespace, and the
# host must have the link up (see service/80-can0.network). Try it without hardware:
#   docker run --rm IMAGE demo --duration 20
ARG BASE=python:3.12-slim-bookworm
FROM ${BASE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/rpic-can
COPY pyproject.toml README.md ./
COPY rpic_can ./rpic_can
COPY sim ./sim
COPY dbc ./dbc
COPY service ./service
RUN python3 -m venv /opt/rpic-can/.venv \
 && /opt/rpic-can/.venv/bin/pip install --no-compile ".[telemetry]" \
 && install -D -m 644 service/rpic-can.toml /etc/rpic-can/rpic-can.toml \
 && useradd --system --home-dir /var/lib/rpic-can --create-home --shell /usr/sbin/nologin rpic-can

ENV PATH=/opt/rpic-can/.venv/bin:$PATH
USER rpic-can
WORKDIR /var/lib/rpic-can
ENTRYPOINT ["rpic-can"]
CMD ["run", "--config", "/etc/rpic-can/rpic-can.toml"]

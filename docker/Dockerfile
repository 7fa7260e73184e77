# lyapcert images, built from the repository root:
#   docker build -f docker/Dockerfile -t lyapcert-api .                     # the service (default)
#   docker build -f docker/Dockerfile --target trainer -t lyapcert-trainer .
# The service needs no torch: numpy, scipy, highspy, pydantic, fastapi, uvicorn.

FROM python:3.11-slim AS base
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN useradd --create-home --uid 10001 lyapcert
WORKDIR /src
COPY pyproject.toml README.md requirements.lock ./
COPY verifier/ verifier/

# --- the trainer (CPU torch only), for docker/compose.yaml --------------------------------------------
FROM base AS trainer
COPY trainer/ trainer/
COPY platoon/ platoon/
# requirements.lock pins the CPU build of torch (2.13.0+cpu), which lives on PyTorch's own index.
RUN pip install --no-cache-dir --extra-index-url https://download.pytorch.org/whl/cpu -c requirements.lock ".[train]" \
    && mkdir /runs && chown lyapcert /runs
USER 10001
WORKDIR /runs
ENTRYPOINT ["python", "-m", "trainer"]

# --- the verification service (last stage: the default target) ---------------------------------------
FROM base AS api
COPY api/ api/
RUN pip install --no-cache-dir -c requirements.lock ".[api]" \
    && mkdir /data && chown lyapcert /data
USER 10001
WORKDIR /data
ENV LYAPCERT_API_HOST=0.0.0.0 \
    LYAPCERT_API_PORT=8000 \
    LYAPCERT_API_DB_PATH=/data/jobs.sqlite3
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2)"]
CMD ["python", "-m", "api"]

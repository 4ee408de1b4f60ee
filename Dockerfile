# One image for every hjepa-lab service of compose.yaml (API + scheduler, Ray head and workers,
# MLflow server), so all of them run the same code and the same pinned dependencies.
# GPU nodes: build with --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128
FROM python:3.11-slim

ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 MUJOCO_GL=egl

# EGL/GL for headless MuJoCo rendering; postgresql-client for pg_isready in health checks.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libgl1 libglib2.0-0 postgresql-client \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
# Dependencies first (their layer is reused while only the code changes): torch from the chosen
# index, so pip never pulls a CUDA build by accident, then the exact pins of constraints.txt.
COPY constraints.txt ./
RUN pip install "torch==2.13.0" --index-url "$TORCH_INDEX_URL" \
 && pip install -c constraints.txt "ray[default]" "mlflow[auth]" fastapi uvicorn sqlalchemy alembic "psycopg[binary]" mujoco gymnasium

COPY pyproject.toml README.md alembic.ini ./
COPY hjepa_core hjepa_core
COPY workers workers
COPY service service
COPY benchmarks benchmarks
COPY migrations migrations
RUN pip install -c constraints.txt .

RUN mkdir -p /data/artifacts /data/mlflow-artifacts /data/mlflow-auth /data/api
EXPOSE 8000 5000 6379 10001
CMD ["hjepa", "--help"]

# The verification service and a trainer that certifies against it over HTTP.
#   docker compose -f docker/compose.yaml up --build
# The trainer's run directory is the named volume "runs" (copy it out with
#   docker compose -f docker/compose.yaml cp trainer:/runs ./runs).
name: lyapcert

services:
  api:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: api
    image: lyapcert-api
    ports:
      - "8000:8000"
    environment:
      LYAPCERT_API_WORKERS: "2"
      LYAPCERT_API_MAX_TIME_LIMIT_S: "300"
      # LYAPCERT_API_TOKEN: "change-me"    # then every /verify and /jobs call needs the bearer token
    volumes:
      - api-data:/data
    restart: unless-stopped

  trainer:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: trainer
    image: lyapcert-trainer
    # --overwrite: a second `up` starts a fresh run in the same volume (a verified checkpoint.json is never
    # replaced by an unverified one); use --resume instead to continue the previous run.
    command: ["--verifier-url", "http://api:8000", "--vehicles", "2", "--out", "/runs/compose", "--overwrite"]
    volumes:
      - runs:/runs
    depends_on:
      api:
        condition: service_healthy

volumes:
  api-data:
  runs:

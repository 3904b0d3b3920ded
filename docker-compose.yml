# The TeLL-Drive training cluster: `docker compose up --build`, `--scale teacher-worker=4`.
# Every service runs `telldrive serve NAME --host 0.0.0.0 --port P`, and each teacher-worker
# `telldrive teacher worker --workers 1`: the commands `telldrive up` runs locally
# (telldrive/cli/up.py; tests/system/test_compose.py keeps them equal).
# Configuration: environment variables, from .env (see .env.example) or the shell.
version: "3.8"

x-telldrive: &telldrive
  build: .
  image: telldrive:latest
  restart: unless-stopped
  stop_grace_period: 60s

# Health checks ask each service's probe (telldrive/cli/up.py PROBES, tested equal): /readyz
# (200 when it can do its job, 503 until then) where a dependent waits for it to be ready
# (memory, trainer); /healthz (200 while the process serves) for the student (it serves before
# any model exists), the teacher (with its LLM endpoint down it still advises, by the rule
# teacher) and the dashboard.
x-healthcheck: &healthcheck
  interval: 5s
  timeout: 3s
  retries: 30
  start_period: 20s

services:
  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes", "--save", ""]
    restart: unless-stopped
    volumes:
      - redis-data:/data
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "redis-cli", "ping"]

  memory:
    <<: *telldrive
    command: ["telldrive", "serve", "memory", "--host", "0.0.0.0", "--port", "8001"]
    environment:
      - TELLDRIVE_API_TOKEN
      - TELLDRIVE_MEMORY_DB_PATH=/data/memory.sqlite3
    volumes:
      - memory-data:/data
    ports:
      - "127.0.0.1:8001:8001"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8001, timeout=2); c.request('GET', '/readyz'); raise SystemExit(c.getresponse().status != 200)"]

  # The HTTP teacher (/advise, /reflect, /metrics with the queue's shared counts); scalable too:
  # no container_name, no fixed host port. The queue is consumed by teacher-worker below.
  teacher:
    <<: *telldrive
    command: ["telldrive", "serve", "teacher", "--host", "0.0.0.0", "--port", "8002"]
    environment:
      - TELLDRIVE_API_TOKEN
      - TELLDRIVE_TEACHER_BACKEND=${TELLDRIVE_TEACHER_BACKEND:-rule}
      - TELLDRIVE_TEACHER_OPENAI_BASE_URL=${TELLDRIVE_TEACHER_OPENAI_BASE_URL:-https://api.openai.com/v1}
      - TELLDRIVE_TEACHER_OPENAI_MODEL=${TELLDRIVE_TEACHER_OPENAI_MODEL:-gpt-4o-mini}
      - TELLDRIVE_TEACHER_OPENAI_API_KEY
      - TELLDRIVE_TEACHER_MEMORY_URL=http://memory:8001
      - TELLDRIVE_TEACHER_REDIS_URL=redis://redis:6379/0
      - TELLDRIVE_TEACHER_QUEUE_WORKERS=0
    expose:
      - "8002"
    depends_on:
      redis:
        condition: service_healthy
      memory:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8002, timeout=2); c.request('GET', '/healthz'); raise SystemExit(c.getresponse().status != 200)"]

  # Queue consumers, one per container, sharing the Redis consumer group: a dead one's entries
  # go to the others after CLAIM_IDLE_MS. Two by default (Compose v2; docker-compose 1.x:
  # --compatibility or --scale teacher-worker=2); more with --scale teacher-worker=N.
  teacher-worker:
    <<: *telldrive
    command: ["telldrive", "teacher", "worker", "--workers", "1"]
    environment:
      - TELLDRIVE_API_TOKEN
      - TELLDRIVE_TEACHER_BACKEND=${TELLDRIVE_TEACHER_BACKEND:-rule}
      - TELLDRIVE_TEACHER_OPENAI_BASE_URL=${TELLDRIVE_TEACHER_OPENAI_BASE_URL:-https://api.openai.com/v1}
      - TELLDRIVE_TEACHER_OPENAI_MODEL=${TELLDRIVE_TEACHER_OPENAI_MODEL:-gpt-4o-mini}
      - TELLDRIVE_TEACHER_OPENAI_API_KEY
      - TELLDRIVE_TEACHER_MEMORY_URL=http://memory:8001
      - TELLDRIVE_TEACHER_REDIS_URL=redis://redis:6379/0
      - TELLDRIVE_TEACHER_CLAIM_IDLE_MS=${TELLDRIVE_TEACHER_CLAIM_IDLE_MS:-10000}
    deploy:
      replicas: 2
    depends_on:
      redis:
        condition: service_healthy
      memory:
        condition: service_healthy

  student:
    <<: *telldrive
    command: ["telldrive", "serve", "student", "--host", "0.0.0.0", "--port", "8003"]
    environment:
      - TELLDRIVE_API_TOKEN
      - TELLDRIVE_STUDENT_REGISTRY=/data/models
      - TELLDRIVE_STUDENT_REDIS_URL=redis://redis:6379/0
    volumes:
      - models:/data/models
    ports:
      - "127.0.0.1:8003:8003"
    depends_on:
      redis:
        condition: service_healthy
    # liveness: it serves (and reloads) before any model is published; /readyz says whether one
    # is loaded. The trainer, which publishes the first model, must not wait for one.
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8003, timeout=2); c.request('GET', '/healthz'); raise SystemExit(c.getresponse().status != 200)"]

  trainer:
    <<: *telldrive
    command: ["telldrive", "serve", "trainer", "--host", "0.0.0.0", "--port", "8004"]
    environment:
      - TELLDRIVE_API_TOKEN
      - TELLDRIVE_TRAINER_RUNS_DIR=/data/runs
      - TELLDRIVE_TRAINER_REGISTRY=/data/models
      - TELLDRIVE_TRAINER_REDIS_URL=redis://redis:6379/0
      - TELLDRIVE_TRAINER_TEACHER_URL=http://teacher:8002
      # Its runs (`telldrive train`) read these: TELLDRIVE_TRAIN_BACKEND=ray with --profile ray
      # sends their rollouts to the Ray cluster below (Ray Client, docs/scaling.md).
      - TELLDRIVE_TRAIN_BACKEND=${TELLDRIVE_TRAIN_BACKEND:-local}
      - TELLDRIVE_RAY_ADDRESS=${TELLDRIVE_RAY_ADDRESS:-ray://ray-head:10001}
    volumes:
      - runs:/data/runs
      - models:/data/models
    ports:
      - "127.0.0.1:8004:8004"
    depends_on:
      redis:
        condition: service_healthy
      teacher:
        condition: service_healthy
      student:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8004, timeout=2); c.request('GET', '/readyz'); raise SystemExit(c.getresponse().status != 200)"]

  dashboard:
    <<: *telldrive
    command: ["telldrive", "serve", "dashboard", "--host", "0.0.0.0", "--port", "8005"]
    environment:
      - TELLDRIVE_API_TOKEN
      - TELLDRIVE_DASHBOARD_MEMORY_URL=http://memory:8001
      # teacher is scaled: the name resolves to one replica per scrape
      - TELLDRIVE_DASHBOARD_TEACHER_URL=http://teacher:8002
      - TELLDRIVE_DASHBOARD_STUDENT_URL=http://student:8003
      - TELLDRIVE_DASHBOARD_TRAINER_URL=http://trainer:8004
      - TELLDRIVE_DASHBOARD_RUNS_DIR=/data/runs
    volumes:
      - runs:/data/runs:ro
    ports:
      - "127.0.0.1:8005:8005"
    depends_on:
      trainer:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8005, timeout=2); c.request('GET', '/healthz'); raise SystemExit(c.getresponse().status != 200)"]

  # --profile ray: a Ray cluster for the trainer's rollout workers (`telldrive train --backend
  # ray`, docs/scaling.md): `TELLDRIVE_TRAIN_BACKEND=ray docker compose --profile ray up
  # --scale ray-worker=4`. The head schedules (no CPUs of its own by default) and serves Ray
  # Client on 10001, where the trainer's runs connect; each ray-worker offers
  # TELLDRIVE_RAY_WORKER_CPUS CPUs, one rollout worker (actor) each.
  ray-head:
    <<: *telldrive
    profiles: ["ray"]
    command: ["ray", "start", "--head", "--port=6379", "--ray-client-server-port=10001", "--num-cpus=${TELLDRIVE_RAY_HEAD_CPUS:-0}", "--include-dashboard=false", "--disable-usage-stats", "--block"]
    shm_size: 2gb
    expose:
      - "6379"
      - "10001"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "ray", "health-check", "--address", "127.0.0.1:6379"]

  ray-worker:
    <<: *telldrive
    profiles: ["ray"]
    command: ["ray", "start", "--address=ray-head:6379", "--num-cpus=${TELLDRIVE_RAY_WORKER_CPUS:-2}", "--disable-usage-stats", "--block"]
    shm_size: 2gb
    deploy:
      replicas: 2
    depends_on:
      ray-head:
        condition: service_healthy

volumes:
  redis-data:
  memory-data:
  models:
  runs:

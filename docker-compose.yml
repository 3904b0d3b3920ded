# The TeLL-Drive training cluster: `docker compose up --build`, `--scale teacher=4`.
# Every service runs `telldrive serve NAME --host 0.0.0.0 --port P`, the command `telldrive up`
# runs locally (telldrive/cli_up.py; tests/system/test_compose.py keeps them equal).
# Configuration: environment variables, from .env (see .env.example) or the shell.
version: "3.8"

x-telldrive: &telldrive
  build: .
  image: telldrive:latest
  restart: unless-stopped
  stop_grace_period: 60s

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
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8001, timeout=2); c.request('GET', '/healthz'); raise SystemExit(c.getresponse().status >= 500)"]

  # Scalable: no container_name, no fixed host port (`docker compose up --scale teacher=4`).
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
      - TELLDRIVE_TEACHER_QUEUE_WORKERS=${TELLDRIVE_TEACHER_QUEUE_WORKERS:-2}
    expose:
      - "8002"
    depends_on:
      redis:
        condition: service_healthy
      memory:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8002, timeout=2); c.request('GET', '/healthz'); raise SystemExit(c.getresponse().status >= 500)"]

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
    # /healthz is 503 until a model is published: answering at all is healthy here.
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8003, timeout=2); c.request('GET', '/healthz'); c.getresponse()"]

  trainer:
    <<: *telldrive
    command: ["telldrive", "serve", "trainer", "--host", "0.0.0.0", "--port", "8004"]
    environment:
      - TELLDRIVE_API_TOKEN
      - TELLDRIVE_TRAINER_RUNS_DIR=/data/runs
      - TELLDRIVE_TRAINER_REGISTRY=/data/models
      - TELLDRIVE_TRAINER_REDIS_URL=redis://redis:6379/0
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
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8004, timeout=2); c.request('GET', '/healthz'); raise SystemExit(c.getresponse().status >= 500)"]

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
      test: ["CMD", "python", "-c", "import http.client as h; c = h.HTTPConnection('127.0.0.1', 8005, timeout=2); c.request('GET', '/healthz'); raise SystemExit(c.getresponse().status >= 500)"]

volumes:
  redis-data:
  memory-data:
  models:
  runs:

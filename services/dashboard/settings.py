"""Dashboard settings: ``TELLDRIVE_DASHBOARD_*``."""

from __future__ import annotations

from pydantic import Field

from telldrive.settings import ServiceSettings, settings_config

PREFIX = "TELLDRIVE_DASHBOARD_"


class Settings(ServiceSettings):
    model_config = settings_config(PREFIX)

    port: int = Field(default=8005, ge=1, le=65535, description="TCP port")
    memory_url: str = Field(default="http://127.0.0.1:8001", description="memory; empty: none")
    teacher_url: str = Field(default="http://127.0.0.1:8002", description="teacher; empty: none")
    student_url: str = Field(default="http://127.0.0.1:8003", description="student; empty: none")
    trainer_url: str = Field(default="http://127.0.0.1:8004", description="trainer; empty: none")
    runs_dir: str | None = Field(
        default=None, description="local directory searched for training runs' log.jsonl"
    )
    scrape_interval_s: float = Field(
        default=2.0, gt=0.0, description="how often the services are scraped [s]"
    )
    timeout_s: float = Field(default=1.5, gt=0.0, description="per upstream request [s]")
    history: int = Field(default=300, ge=2, description="scrapes kept for the live charts")
    max_points: int = Field(
        default=400, ge=2, description="points per training curve sent to the page"
    )
    max_runs: int = Field(default=12, ge=1, description="training runs shown at most")
    poll_ms: int = Field(default=2000, ge=100, description="how often the page refreshes [ms]")

    def service_urls(self) -> dict[str, str]:
        """Configured services by name, in display order (an empty URL leaves one out)."""
        urls = {
            "memory": self.memory_url,
            "teacher": self.teacher_url,
            "student": self.student_url,
            "trainer": self.trainer_url,
        }
        return {name: url.rstrip("/") for name, url in urls.items() if url}

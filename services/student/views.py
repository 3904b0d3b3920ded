"""What /models shows, and the metrics a reload updates (shared by the routers and the watcher)."""

from __future__ import annotations

from services.student.metrics import StudentMetrics
from services.student.serving import ModelSet, ReloadResult
from telldrive import registry
from telldrive.schemas import ModelPublic


def model_views(models: ModelSet) -> list[ModelPublic]:
    out = []
    for scenario in models.settings.scenarios:
        m = models.models.get(scenario)
        try:
            pointer = registry.current(models.root, scenario)
            current = pointer.version if pointer else None
        except registry.RegistryError:
            current = None
        out.append(
            ModelPublic(
                scenario=scenario,
                version=m.version if m else None,
                algo=m.algo if m else None,
                engine=m.engine.name if m else None,
                action_names=list(m.action_names) if m else [],
                observation_shape=list(m.shape) if m else None,
                ego_state=m.ego_state if m else None,
                loaded_at=m.loaded_at if m else None,
                registry_current=current,
                registry_versions=registry.versions(models.root, scenario),
                last_error=models.errors.get(scenario),
            )
        )
    return out


def record_reloads(metrics: StudentMetrics, models: ModelSet, results: list[ReloadResult]) -> None:
    for r in results:
        if r.status in ("loaded", "refused"):
            metrics.reloads.labels(r.scenario, r.status).inc()
    for scenario in models.settings.scenarios:
        m = models.models.get(scenario)
        metrics.version.labels(scenario).set(m.version if m else 0)

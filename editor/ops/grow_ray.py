"""A grow's spawns as Ray tasks (no Qt here; Ray is imported only when asked for).

Each task carries its inputs (the `SpawnTask`: source panoramas and depths, settings) and
returns its `SpawnResult`; on a cluster the model files travel through the object store,
each checked on arrival against its SHA-256 (`editor.ops.model_files`). A diffusion task
asks for a GPU when the backend runs on one here.
"""

from __future__ import annotations

import os
from concurrent.futures import Future
from dataclasses import replace
from typing import Any, Callable

from ..base.errors import BadInput
from ..restoration.restore import RestoreSettings, resolve_backend
from .grow_plan import SpawnTask, run_task
from .model_files import models_for

INSTALL = "pip install -e '.[ray]'"


class RayMissing(BadInput):
    """`--ray` without Ray (the optional extra) installed."""


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RayMissing(f"running on Ray needs the ray extra: {INSTALL}") from None
    return ray


class ObjectBytes:
    """A model file's bytes in the object store, fetched when a worker needs them."""

    def __init__(self, ref):
        self.ref = ref

    def __call__(self) -> bytes:
        return import_ray().get(self.ref)


def _run_on_ray(task_fn: Callable, task: SpawnTask):
    return task_fn(task)


def uses_gpu(settings: RestoreSettings | None) -> bool:
    """Whether a spawn with these settings runs its model on a GPU (diffusion with CUDA)."""
    if settings is None or resolve_backend(settings.backend) != "diffusion":
        return False
    from ..restoration.onnx_session import available_providers
    return "CUDAExecutionProvider" in available_providers()


class RayExecutor:
    """Tasks on the cluster at `address` ("local": a Ray started here, with the machine's
    cores, ended with the grow); `workers` at most at once (default: the cluster's CPUs)."""

    runs_here = False

    def __init__(self, address: str, workers: int | None = None,
                 task_fn: Callable = run_task, settings: RestoreSettings | None = None):
        ray = self.ray = import_ray()
        self._owned = not ray.is_initialized()
        if self._owned:
            if address == "local":
                ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                         log_to_driver=False, configure_logging=False)
            else:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = workers or cpus
        self.task_fn = task_fn
        self._remote = ray.remote(num_cpus=1, num_gpus=1 if uses_gpu(settings) else 0,
                                  max_retries=0)(_run_on_ray)
        self._refs: list = []
        # Another machine may not have the model's path: its bytes go in the object store.
        self._models = tuple(replace(m, blob=ObjectBytes(ray.put(open(m.path, "rb").read())))
                             for m in models_for(settings)) \
            if settings is not None and address != "local" else None

    def submit(self, task: SpawnTask) -> Future:
        if self._models is not None:
            task = replace(task, models=self._models)
        ref = self._remote.remote(self.task_fn, task)
        self._refs.append(ref)
        return ref.future()

    def cancel_all(self) -> None:
        for ref in self._refs:
            try:
                self.ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 — one already finished, or the cluster went
                pass

    def close(self) -> None:
        self._refs.clear()
        if self._owned:
            self.ray.shutdown()

"""The deterministic shard plan: which sample indices (and keys) each shard holds, which shards a job
of an array owns, and whether a finished shard's record still covers its plan."""

from __future__ import annotations

from dataclasses import dataclass

from generator.recipe import Recipe
from generator.scene.description import sample_key


@dataclass(frozen=True)
class ShardPlan:
    split: str
    shard: int
    indices: tuple[int, ...]
    views_per_scene: int = 1

    @property
    def name(self) -> str:
        return f"{self.split}-{self.shard:06d}"


def shard_plans(recipe: Recipe, samples: int | None = None) -> list[ShardPlan]:
    n = recipe.samples if samples is None else samples
    k = recipe.samples_per_shard
    return [
        ShardPlan(recipe.split, s, tuple(range(s * k, min(n, (s + 1) * k))), recipe.views_per_scene)
        for s in range((n + k - 1) // k)
    ]


def select_shards(plans: list[ShardPlan], shard: int | None, num_shards: int | None) -> list[ShardPlan]:
    """Shards owned by job `shard` of `num_shards` (a SLURM array task, a k8s index)."""
    if num_shards is None:
        return plans
    return [p for p in plans if p.shard % num_shards == shard]


def plan_keys(plan: ShardPlan, views_per_scene: int | None = None) -> list[str]:
    v = views_per_scene or plan.views_per_scene
    return [sample_key(i // v, i % v) for i in plan.indices]


def record_if_planned(record: dict, plan: ShardPlan) -> dict | None:
    """`record` if it covers exactly the planned keys of `plan` (rendered or failed), else None
    (e.g. the sample count grew and the last shard must take more samples)."""
    planned = set(plan_keys(plan))
    covered = set(record["keys"]) | {f["key"] for f in record["failures"]}
    return record if covered == planned else None

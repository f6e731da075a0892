"""The synthetic presets as datasets.

`holyrood-paradise-sim`, `lighthouse-bell412-sim` and `hkairport-amtown-sim`.

Each generates its SemanticKITTI tree on first use (lzbench.sim.generate) into
cache_dir()/data/<name>/<scale>-seed<seed>/ and then reads it back through exactly the code path
real data takes. Generation goes to a temporary sibling folder renamed into place at the end, so
an interrupted run never leaves a half tree; a finished tree is reused.
"""

from __future__ import annotations

from pathlib import Path

from lzbench.dataset import Dataset, cache_dir
from lzbench.registry import register_dataset


class SyntheticDataset(Dataset):
    kind = "synthetic"
    preset: str = ""

    def __init__(self, root: str | Path | None = None, scale: str = "quick", seed: int = 0, **kw):
        # scans: override the scale's scans per sequence (tests, quick looks)
        self.scans = kw.pop("scans", None)
        super().__init__(root=root, scale=scale, seed=seed, **kw)
        if self._root is None:
            self._root = cache_dir() / "data" / self.name / f"{scale}-seed{int(seed)}"

    def ensure_ready(self, progress: bool = True) -> Path:
        if not (self.root / "dataset.json").exists():
            from lzbench.sim.generate import generate

            generate(
                self.preset or self.name,
                self.scale,
                self.seed,
                self.root,
                force=True,
                progress=progress,
                scans=self.scans,
            )
        return self.root


@register_dataset("holyrood-paradise-sim")
class HolyroodParadiseSim(SyntheticDataset):
    preset = "holyrood-paradise-sim"
    description = (
        "synthetic: VLP-16 on a hexacopter; football field, marine-base parking lot, water, rock armour"
    )


@register_dataset("lighthouse-bell412-sim")
class LighthouseBell412Sim(SyntheticDataset):
    preset = "lighthouse-bell412-sim"
    description = (
        "synthetic: VLP-16; helipad, ocean, snowy rocks (28 m), taxiway (25 m), airport town loop (168 m)"
    )


@register_dataset("hkairport-amtown-sim")
class HKairportAMtownSim(SyntheticDataset):
    preset = "hkairport-amtown-sim"
    description = "synthetic: Livox Avia on a quadrotor; concrete runway at 80 m, rural town at 12 m/s"

"""The ``cars`` method's config and presets (docs/classical.md, "Config and presets").

CARS has no training schedule: a preset only chooses how many stereo pairs CARS matches (its
cost grows with them), the other fields are the same in every preset.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from methods.builtin import METHOD_PRESETS

# pairs matched per preset: tiny is the CI / smoke size, cpu the default benchmark
PRESET_PAIRS = {"spec": 6, "paper": 6, "cpu": 4, "tiny": 2}


@dataclass(frozen=True)
class CARSConfig:
    # at most this many stereo pairs of training views, those whose convergence angle (from the
    # views' affine cameras) is nearest ``target_angle_deg`` within [min, max]
    max_pairs: int = 4
    min_angle_deg: float = 3.0
    max_angle_deg: float = 45.0
    target_angle_deg: float = 15.0
    # CARS's search range, from the scene's altitude bounds (min_alt, max_alt, every method's
    # input): the sparse step's elevation deltas are +-(max_alt - min_alt + elevation_margin_m)
    # and its disparity-bound margins elevation_margin_m (CARS's defaults, -1000 / +9000 m and
    # 500 / 1000 m margins, leave no valid match on images of a few hundred pixels)
    elevation_margin_m: float = 10.0
    # the ROI handed to CARS: the DSM grid's bounds plus this margin, metres
    roi_margin_m: float = 10.0
    # CARS's multiprocessing workers; 0: follow --threads (torch's thread count of the job)
    workers: int = 0
    timeout_s: float = 3600.0  # the CARS subprocess is killed past this

    def validate(self) -> None:
        if self.max_pairs < 1:
            raise ValueError(f"max_pairs must be >= 1, got {self.max_pairs}")
        if not 0.0 <= self.min_angle_deg < self.max_angle_deg <= 90.0:
            raise ValueError(f"need 0 <= min_angle_deg < max_angle_deg <= 90, got "
                             f"{self.min_angle_deg}, {self.max_angle_deg}")
        for name in ("elevation_margin_m", "roi_margin_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers}")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s}")


def preset_config(preset: str = "cpu") -> CARSConfig:
    if preset not in METHOD_PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(METHOD_PRESETS)}")
    return replace(CARSConfig(), max_pairs=PRESET_PAIRS[preset])

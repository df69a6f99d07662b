"""Run names: the one type that formats and parses ``<scene>-<variant>-a<alpha>-s<seed>[-<tag>]``.

``RunName.of(cfg, tag)`` names a config's run; ``str(name)`` is its folder name (run folders,
``results/runs/``); ``name.row`` is its scene-free table row ``<variant>-a<alpha>-s<seed>``;
``RunName.parse(text)`` reads a folder name back (``None`` when it is not one).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from kagt_jax.config import Config
from kagt_jax.variants import VARIANTS

_VARIANT = "|".join(sorted(VARIANTS, key=len, reverse=True))
_PATTERN = re.compile(r"(?P<scene>.+?)-(?P<variant>" + _VARIANT +
                      r")-a(?P<alpha>[0-9.e+-]+?)-s(?P<seed>\d+)(?:-(?P<tag>[A-Za-z0-9_.]+))?")


@dataclass(frozen=True)
class RunName:
    scene: str
    variant: str
    alpha: float
    seed: int
    tag: str | None = None

    @classmethod
    def of(cls, cfg: Config, tag: str | None = None) -> RunName:
        return cls(cfg.scene, cfg.model.variant, cfg.train.alpha, cfg.train.seed, tag)

    @property
    def row(self) -> str:
        return f"{self.variant}-a{self.alpha:g}-s{self.seed}"

    def __str__(self) -> str:
        name = f"{self.scene}-{self.row}"
        return f"{name}-{self.tag}" if self.tag else name

    @classmethod
    def parse(cls, text: str) -> RunName | None:
        m = _PATTERN.fullmatch(text)
        if m is None:
            return None
        try:
            alpha = float(m["alpha"])
        except ValueError:
            return None
        return cls(m["scene"], m["variant"], alpha, int(m["seed"]), m["tag"])

"""Tiny runs for the engine tests: synthetic data at 48x160 and a width-1/8 SGNet."""

from __future__ import annotations

from pathlib import Path

import yaml

from semstereo.config import SynthConfig, config_from_dict
from semstereo.data.synthetic import ensure_synthetic
from semstereo.engine.run import run_training

SIZE = [48, 160]


def make_synthetic(root: Path) -> Path:
    """Scene01 (train) and Scene02 (val), 2 frames each, one variation."""
    return ensure_synthetic(
        root, SynthConfig(scenes=2, frames_per_scene=2, size=SIZE, seed=3, variations=["clone"])
    )


def tiny_config(data_root: Path, **sections) -> dict:
    """A config dict for a tiny but complete SGNet run on ``data_root``."""
    spec = {"name": "vkitti2", "root": str(data_root), "variations": ["clone"]}
    cfg = {
        "name": "tiny",
        "seed": 1,
        "data": {
            "label_set": "vkitti2",
            "train": [{**spec, "split": "train"}],
            "val": [{**spec, "split": "val"}],
            "augment": {"crop_size": [32, 96], "photometric": True},
            "num_workers": 0,
        },
        "model": {
            "backbone": "psmnet",
            "max_disp": 16,
            "width": 0.125,
            "spp_pool_sizes": [4, 2, 1, 1],
            "semantic": {"enabled": True, "channels": 16, "pool_sizes": [1, 2]},
            "confidence": {"enabled": True, "channels": 4},
            "residual": {"enabled": True},
        },
        "loss": {"boundary": {"enabled": True}, "smooth": {"enabled": True}},
        "train": {
            "max_steps": 4,
            "batch_size": 1,
            "ckpt_every": 2,
            "eval_every": 0,
            "log_every": 1,
            "image_every": 2,
            "keep_last": 5,
            "device": "cpu",
        },
    }
    for key, value in sections.items():
        cfg[key] = {**cfg.get(key, {}), **value}
    return cfg


def write_config(path: Path, cfg: dict) -> Path:
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def train_tiny(data_root: Path, out: Path, steps: int, **sections) -> Path:
    """Train the tiny SGNet of :func:`tiny_config` for ``steps`` steps; its last checkpoint.

    A few dozen steps bring the batch-norm statistics close to the activations', which keeps
    float32 rounding from swinging the disparity (what a comparison between two numerically
    different runs of the model, an exported file say, needs); 2 steps do not.
    """
    train = {"max_steps": steps, "ckpt_every": steps, "log_every": steps, "image_every": 0}
    train.update(sections.pop("train", {}))
    cfg = config_from_dict(tiny_config(data_root, train=train, **sections))
    run_training(cfg, out, progress=False)
    return out / "checkpoints" / f"step_{steps:07d}.pt"

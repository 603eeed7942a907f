"""configs/ablations/synthetic_modules.yaml, SGNet Table 3 on the real-time network on CPU:
the grid loads, its five variants resolve to FAMNet with exactly the modules each row names,
and every variant sees the same data and the same training (a fair comparison)."""

from pathlib import Path

from semstereo.analysis.ablation import load_grid
from semstereo.analysis.profile import count_parameters
from semstereo.config import to_dict
from semstereo.models import build_model

GRID = Path(__file__).resolve().parents[1] / "configs" / "ablations" / "synthetic_modules.yaml"
ROWS = ["Baseline", "Baseline-C", "Baseline-R", "Baseline-CR", "Baseline-CRL"]
# the submodules each row adds to FAMNet (the loss module adds losses, no parameters)
MODULES = {
    "Baseline": set(),
    "Baseline-C": {"semantic", "confidence"},
    "Baseline-R": {"semantic", "residual"},
    "Baseline-CR": {"semantic", "confidence", "residual"},
    "Baseline-CRL": {"semantic", "confidence", "residual"},
}
FAMNET = {"features", "cost_volume", "aggregation", "upsampling"}


def test_the_grid_resolves_every_row_of_table_3_on_famnet():
    grid = load_grid(GRID)
    assert [v.name for v in grid.variants] == ROWS
    assert grid.reference == "Baseline"
    marks = [list(grid.module_values(v).values()) for v in grid.variants]
    assert marks == [
        [False, False, False, False],
        [True, True, False, False],
        [True, False, True, False],
        [True, True, True, False],
        [True, True, True, True],
    ]
    params = {}
    for name in ROWS:
        cfg = grid.configs[name]
        assert cfg.model.network == "famnet"
        model = build_model(cfg)
        params[name], by_module = count_parameters(model)
        assert set(by_module) == FAMNET | MODULES[name], name
    # the FAMNet trunk is the same network in every row: only the added modules differ
    trunk = count_parameters(build_model(grid.configs["Baseline"]))[1]
    crl = count_parameters(build_model(grid.configs["Baseline-CRL"]))[1]
    assert all(trunk[k] == crl[k] for k in FAMNET)
    assert params["Baseline-CR"] == params["Baseline-CRL"]


def test_every_row_trains_on_the_same_harder_data_with_the_same_schedule():
    grid = load_grid(GRID)
    trees = {name: to_dict(grid.configs[name]) for name in ROWS}
    for name in ROWS:
        assert trees[name]["data"] == trees["Baseline"]["data"], name
        assert trees[name]["train"] == trees["Baseline"]["train"], name
    data = grid.configs["Baseline"].data
    assert all(e.synthesize for e in data.train + data.val)
    train_scenes = {s for e in data.train for s in e.scenes}
    val_scenes = {s for e in data.val for s in e.scenes}
    assert not train_scenes & val_scenes  # validation scenes are never trained on
    hard = data.synthetic.hard
    assert min(hard.low_texture, hard.reflective, hard.illumination, hard.noise, hard.repeated) > 0
    cfg = grid.configs["Baseline"].train
    assert cfg.device == "cpu" and cfg.num_threads == 1  # two runs side by side on 2 cores

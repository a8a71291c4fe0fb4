"""Recipes: the shipped ones validate, overrides apply, bad fields are named, model configs derive."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from services.central_learner.training.episodes import select_episodes
from services.central_learner.training.recipe import DataSource, RecipeError, Selection, load_recipe, model_configs
from tests.training.conftest import tiny_recipe, write_recipe

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("name", ["quick.yaml", "medium.yaml", "full.yaml", "fit.yaml", "fit_more.yaml"])
def test_shipped_recipes_validate(name: str) -> None:
    recipe = load_recipe(CONFIGS / name)
    ae, lam, wm, policy = model_configs(recipe)
    assert wm is not None and policy.wm == wm
    assert (wm.latent_grid, wm.latent_channels, wm.z_dim) == (ae.latent_grid, ae.latent_channels, lam.z_dim)
    assert recipe.stage3.data.sources == ("arm7",) and recipe.stage3.data.splits == ("seen",)
    assert recipe.data.generate, "a shipped recipe says how to make its episodes"


def test_overrides_and_errors(tmp_path: Path) -> None:
    path = write_recipe(tmp_path / "r.yaml", tiny_recipe(tmp_path / "data", tmp_path / "run"))
    recipe = load_recipe(path, ["stage3.optim.steps=7", "model.policy.action_space=padded"])
    assert recipe.stage3.optim.steps == 7
    assert model_configs(recipe)[3].action_space == "padded"
    with pytest.raises(RecipeError, match=r"stage3\.optim\.stepz"):
        load_recipe(path, ["stage3.optim.stepz=7"])
    with pytest.raises(RecipeError, match="unknown field 'depth'"):
        model_configs(load_recipe(path, ["model.policy.depth=3"]))
    with pytest.raises(RecipeError, match="contradicts"):
        model_configs(load_recipe(path, ["model.wm.z_dim=9"]))
    with pytest.raises(RecipeError, match="stage1 is required"):
        load_recipe(path, ["stage1=null"])
    assert model_configs(load_recipe(path, ["stage1=null", "model.wm=null"]))[2] is None


def test_a_base_recipe_lies_underneath(tmp_path: Path) -> None:
    write_recipe(tmp_path / "base.yaml", tiny_recipe(tmp_path / "data", tmp_path / "run"))
    (tmp_path / "top.yaml").write_text(
        "base: base.yaml\nname: top\nstage3: {optim: {steps: 9}}\nmodel: {policy: {expert: {wm_drop: 0.5}}}\n"
    )
    base, top = load_recipe(tmp_path / "base.yaml"), load_recipe(tmp_path / "top.yaml")
    assert top.name == "top" and top.stage3.optim.steps == 9
    assert top.stage3.optim.batch_size == base.stage3.optim.batch_size  # merged, not replaced
    policy = model_configs(top)[3]
    assert policy.expert.wm_drop == 0.5 and policy.expert.dim == model_configs(base)[3].expert.dim
    assert top.stage2 == base.stage2 and top.data == base.data
    (tmp_path / "loop.yaml").write_text("base: loop.yaml\nname: loop\n")
    with pytest.raises(RecipeError, match="leads back to itself"):
        load_recipe(tmp_path / "loop.yaml")
    (tmp_path / "missing.yaml").write_text("base: nowhere.yaml\nname: m\n")
    with pytest.raises(RecipeError, match=r"nowhere\.yaml: no such file"):
        load_recipe(tmp_path / "missing.yaml")


def test_the_fit_recipe_is_medium_with_the_measured_overrides() -> None:
    medium, fit = load_recipe(CONFIGS / "medium.yaml"), load_recipe(CONFIGS / "fit.yaml")
    overridden = load_recipe(CONFIGS / "medium.yaml", [
        "name=fit", "run_dir=runs/fit", "stage1.lam.steps=2500", "stage3.optim.steps=8000",
        "stage3.fast_fraction=0.25", "model.policy.expert.wm_norm=true", "model.policy.expert.wm_drop=0.5",
    ])  # fmt: skip
    assert fit == overridden != medium


def test_fit_more_is_fit_with_more_stage3_demos_and_steps() -> None:
    fit, more = load_recipe(CONFIGS / "fit.yaml"), load_recipe(CONFIGS / "fit_more.yaml")
    assert (more.stage1, more.stage2, more.model) == (fit.stage1, fit.stage2, fit.model)
    assert more.stage3.optim.steps == 2 * fit.stage3.optim.steps
    assert more.stage3.model_copy(update={"optim": fit.stage3.optim}) == fit.stage3
    added = [d for d in more.data.dirs if d not in fit.data.dirs]
    assert len(added) == 1 and set(fit.data.dirs) < set(more.data.dirs)
    (job,) = [j for j in more.data.generate if Path(j.out) == added[0]]
    assert job.source == "arm7" and job.seed not in {j.seed for j in fit.data.generate}
    # Stages 1-2 keep the first episodes per (source, task) by file path: every file of the added
    # directory must sort after those of the same source's directories, or they would read other episodes.
    same_source = [Path(j.out) for j in fit.data.generate if j.source == job.source]
    assert all(f"{added[0]}/" > f"{d}/" for d in same_source)
    assert [j for j in more.data.generate if j != job] == list(fit.data.generate)


def test_a_share_reads_the_first_episodes_of_each_task_and_nests(episodes_dir: Path) -> None:
    data = DataSource(dirs=(episodes_dir,))

    def chosen(**shares: float) -> list[Path]:
        sel = Selection(sources=("arm7", "human"), channel="implicit", shares=shares)
        return [r.path for r in select_episodes(data, sel)]

    every = chosen()
    half = chosen(arm7=0.5)  # cube_in_bin keeps 1 of 2, peg_in_hole its 1 (rounded up), human all
    assert len(every) == 5 and len(half) == 4 and set(half) < set(every)
    assert [p for p in every if "arm7-cube_in_bin" in p.name][:1] == [p for p in half if "arm7-cube_in_bin" in p.name]
    with pytest.raises(ValidationError, match="not one of the sources"):
        Selection(sources=("arm7",), channel="implicit", shares={"human": 0.5})
    with pytest.raises(ValidationError, match=r"not in \(0, 1\]"):
        Selection(sources=("human",), channel="implicit", shares={"human": 0.0})

"""Recipes: the shipped ones validate, overrides apply, bad fields are named, model configs derive."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.central_learner.training.recipe import RecipeError, load_recipe, model_configs
from tests.training.conftest import tiny_recipe, write_recipe

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("name", ["quick.yaml", "medium.yaml", "full.yaml"])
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

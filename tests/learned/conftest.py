"""Fixtures of the learned tests: one torch thread, models with sensitive random weights, the golden model.

Random weights follow the scale rules of the golden fill recipe (gain 1.3 / sqrt(fan_in), norm
scales near 1, score regressors x 10, descriptor projection x 0.15) so that hypotheses, scores and
fusions differ clearly; the library's default initialisation makes all hypotheses nearly equal.
"""

import copy
import math

import pytest
import torch

import learned

from .golden import build_state_dict

torch.set_num_threads(1)

_MULT = {"pose_head.rot_score_out.weight": 10.0, "pose_head.trans_score_out.weight": 10.0,
         "matcher.desc_proj.weight": 0.15, "matcher.desc_proj.bias": 0.15}


def randomise(model: torch.nn.Module, seed: int) -> torch.nn.Module:
    """Fill every parameter of ``model`` (a NopeSAC, PoseHead or PlaneMatcher) from ``seed``, in place."""
    prefix = {learned.PoseHead: "pose_head.", learned.PlaneMatcher: "matcher."}.get(type(model), "")
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            z = torch.randn(p.shape, generator=gen, dtype=torch.float64)
            if p.dim() >= 2:
                v = z * 1.3 / math.sqrt(p[0].numel())
            elif name.endswith(".weight"):
                v = 1.0 + 0.1 * z
            else:
                v = 0.1 * z
            p.copy_(v * _MULT.get(prefix + name, 1.0))
    return model


@pytest.fixture(scope="session")
def random_model_f64():
    """A NopeSAC with sensitive random weights, float64, eval mode (copy before changing it)."""
    return randomise(learned.NopeSAC(), seed=7).double().eval()


@pytest.fixture
def random_head(random_model_f64):
    """A private float64 copy of the random pose head, eval mode."""
    return copy.deepcopy(random_model_f64.pose_head)


@pytest.fixture(scope="session")
def official_state_dict_golden(shared_dir):
    """The official full-model state_dict of the golden vectors (camera and matching heads, fill recipe)."""
    return {**build_state_dict(shared_dir, "camera_head"), **build_state_dict(shared_dir, "matching_head")}


@pytest.fixture(scope="session")
def golden_models(official_state_dict_golden):
    """{"float64": model, "float32": model}: the golden weights loaded through load_official_state_dict."""
    loaded = learned.load_official_state_dict(official_state_dict_golden)
    return {"float32": loaded.model.eval(), "float64": copy.deepcopy(loaded.model).double().eval()}

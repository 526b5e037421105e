"""Skills: what a skill is (``SkillSpec``), its model (``TPHSMM``, learned by EM), retrieval and a library.

Pure torch: importing this package loads neither the backends nor Hydra nor Lightning.
"""

from gtn_torch.skills.demos import SkillDemo
from gtn_torch.skills.io import load_model, save_model
from gtn_torch.skills.library import SkillLibrary
from gtn_torch.skills.retrieval import Retrieval, retrieve
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.skills.synthetic import make_reaching_dataset
from gtn_torch.skills.tp_hsmm import TPHSMM, fit
from gtn_torch.trajectory import ReferenceTrajectory

__all__ = [
    "ReferenceTrajectory",
    "Retrieval",
    "SkillDemo",
    "SkillLibrary",
    "SkillSpec",
    "TPHSMM",
    "fit",
    "load_model",
    "make_reaching_dataset",
    "retrieve",
    "save_model",
]

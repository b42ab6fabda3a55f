"""A MultibodyPlant from a shipped SDF template whose ``$names`` a parameter dataclass
fills in."""

from __future__ import annotations

from dataclasses import asdict
from string import Template

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from fbl_drake.models import model_text


def MakeTemplatePlant(model: str, params) -> MultibodyPlant:
    """A finalized continuous-time MultibodyPlant of the shipped SDF template ``model``
    (in ``fbl_drake.models``), each ``$name`` in it replaced by the field ``name`` of
    ``params``, and gravity ``params.gravity`` along -z.

    Args:
        model: the template's file name (``"cart_pole.sdf"``).
        params: a dataclass of numbers, one per ``$name`` of the template, with a
            ``gravity`` (m/s²).
    """
    sdf = Template(model_text(model)).substitute(
        {k: repr(float(v)) for k, v in asdict(params).items()}
    )
    plant = MultibodyPlant(time_step=0.0)
    Parser(plant).AddModelsFromString(sdf, "sdf")
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -params.gravity])
    plant.Finalize()
    return plant

"""True plants and nominal models, each family behind one PlantFactory."""

from fbl_drake.plants.double_pendulum import (
    DoublePendulumFactory,
    DoublePendulumParams,
    MakeDoublePendulumPlant,
)
from fbl_drake.plants.plant_factory import PlantFactory, StateBox

PLANT_FACTORIES = {DoublePendulumFactory.name: DoublePendulumFactory}

__all__ = [
    "PLANT_FACTORIES",
    "DoublePendulumFactory",
    "DoublePendulumParams",
    "MakeDoublePendulumPlant",
    "PlantFactory",
    "StateBox",
]

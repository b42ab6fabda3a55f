"""True plants and nominal models, each family behind one PlantFactory."""

from fbl_drake.plants.double_pendulum import (
    DoublePendulumFactory,
    DoublePendulumParams,
    MakeDoublePendulumPlant,
)
from fbl_drake.plants.plant_factory import PlantFactory, StateBox
from fbl_drake.plants.quadrotor import QuadrotorFactory
from fbl_drake.plants.quadrotor_plant import QuadrotorParams, QuadrotorPlant

PLANT_FACTORIES = {
    DoublePendulumFactory.name: DoublePendulumFactory,
    QuadrotorFactory.name: QuadrotorFactory,
}

__all__ = [
    "PLANT_FACTORIES",
    "DoublePendulumFactory",
    "DoublePendulumParams",
    "MakeDoublePendulumPlant",
    "PlantFactory",
    "QuadrotorFactory",
    "QuadrotorParams",
    "QuadrotorPlant",
    "StateBox",
]

"""True plants and nominal models, each family behind one PlantFactory."""

from fbl_drake.plants.acrobot import AcrobotFactory
from fbl_drake.plants.arm import ArmFactory
from fbl_drake.plants.arm_effects import ArmEffects
from fbl_drake.plants.arm_hand import ArmHandFactory
from fbl_drake.plants.arm_plant import ArmParams, ArmPlant, MakeArmModel
from fbl_drake.plants.cart_pole import CartPoleFactory, CartPoleParams, MakeCartPolePlant
from fbl_drake.plants.context_parameter_factory import ContextParameterFactory
from fbl_drake.plants.double_pendulum import (
    DoublePendulumFactory,
    DoublePendulumParams,
    MakeDoublePendulumPlant,
)
from fbl_drake.plants.multibody_family import (
    MakeMultibodyPlant,
    MultibodyFamily,
    MultibodyScale,
    SetMultibodyScale,
)
from fbl_drake.plants.plant_factory import PlantFactory, StateBox
from fbl_drake.plants.quadrotor import QuadrotorFactory
from fbl_drake.plants.quadrotor_plant import QuadrotorParams, QuadrotorPlant

PLANT_FACTORIES = {
    DoublePendulumFactory.name: DoublePendulumFactory,
    QuadrotorFactory.name: QuadrotorFactory,
    ArmFactory.name: ArmFactory,
    ArmHandFactory.name: ArmHandFactory,
    CartPoleFactory.name: CartPoleFactory,
    AcrobotFactory.name: AcrobotFactory,
}

__all__ = [
    "PLANT_FACTORIES",
    "AcrobotFactory",
    "ArmEffects",
    "ArmFactory",
    "ArmHandFactory",
    "ArmParams",
    "ArmPlant",
    "CartPoleFactory",
    "CartPoleParams",
    "ContextParameterFactory",
    "DoublePendulumFactory",
    "DoublePendulumParams",
    "MakeArmModel",
    "MakeCartPolePlant",
    "MakeDoublePendulumPlant",
    "MakeMultibodyPlant",
    "MultibodyFamily",
    "MultibodyScale",
    "PlantFactory",
    "QuadrotorFactory",
    "QuadrotorParams",
    "QuadrotorPlant",
    "SetMultibodyScale",
    "StateBox",
]

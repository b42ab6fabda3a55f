"""InstantiateTemplate: the same instantiations as pydrake's own lookup, and pydrake's
lookup restored after."""

import inspect
import sys

from pydrake.autodiffutils import AutoDiffXd
from pydrake.common import cpp_template
from pydrake.symbolic import Expression
from pydrake.systems import scalar_conversion

from fbl_drake import drake_templates
from fbl_drake.drake_templates import InstantiateTemplate
from fbl_drake.plants.quadrotor_plant import QuadrotorPlant, QuadrotorPlant_


def _nested_lookup(lookup):
    return lookup()  # frame 2 of the lookup: this test module's caller below


def test_the_frame_lookup_names_the_module_pydrakes_names():
    def caller():
        return (
            _nested_lookup(drake_templates._module_of_frame),
            _nested_lookup(cpp_template._get_module_from_stack),
        )

    ours, pydrakes = caller()
    assert ours is pydrakes is sys.modules[__name__]
    assert ours is inspect.getmodule(inspect.currentframe())


def test_instantiations_are_the_templates_own_and_the_lookup_is_restored():
    before = (cpp_template._get_module_from_stack, scalar_conversion._get_module_from_stack)
    instances = InstantiateTemplate(QuadrotorPlant_, (None, AutoDiffXd, Expression))
    assert instances == [
        QuadrotorPlant_[None],
        QuadrotorPlant_[AutoDiffXd],
        QuadrotorPlant_[Expression],
    ]
    assert instances[0] is QuadrotorPlant
    assert (cpp_template._get_module_from_stack, scalar_conversion._get_module_from_stack) == before
    plant = QuadrotorPlant()
    assert type(plant.ToAutoDiffXd()) is instances[1]
    assert type(plant.ToSymbolic()) is instances[2]

"""One schema per node: schema, config/*.yaml and what each node declares agree; one rule each.

The nodes are instantiated in-process with rclpy (their own context and domain) and their
declared parameters and descriptors are read back; a bad value is given to a node as
``ros2 param set`` gives it (``set_parameters``, the service's code path) and to the offline
loader that reads the same parameter.
"""

from __future__ import annotations

import math
import pathlib
import re

import pytest

from emps_control import compensation
from emps_control.config import NODES, load_config, load_plant_params, node_schema
from emps_control.design import DesignSettings
from emps_control.friction_model import FrictionModelParams
from emps_control.nodes import plant_loop
from emps_control.reference import PROFILE_NAMES, ReferenceParamError, build_profile
from emps_plant_sim.parameter_schema import Rule, Schema, SchemaError
from emps_plant_sim.params import PlantParamError, PlantParams

REPO = pathlib.Path(__file__).resolve().parent.parent
FRAMEWORK = {"use_sim_time", "executor", "start_type_description_service"}
# Parameters whose descriptor range is narrowed by a relation check (the drive's limits).
NARROWED = {"disturbance.step_force", "friction_model.ms_pos_init",
            "friction_model.ms_neg_init", "peak_acceleration"}


def _node_class(node: str):
    from emps_control.nodes import controller_node, plant_node, recorder_node, reference_node

    return {"plant_sim": plant_node.PlantSimNode, "controller": controller_node.ControllerNode,
            "reference_generator": reference_node.ReferenceNode,
            "recorder": recorder_node.RecorderNode}[node]


def _start(node: str, context, tmp_path, overrides=()):
    from rclpy.parameter import Parameter

    extra = [Parameter(name, value=value) for name, value in overrides]
    if node == "recorder":
        extra.append(Parameter("output_dir", value=str(tmp_path / "bag")))
    return _node_class(node)(context=context, parameter_overrides=extra)


def _stop(instance) -> None:
    if hasattr(instance, "finalise"):
        instance.finalise(log=False)
    instance.destroy_node()


# -- the schemas and the files ----------------------------------------------------------------


@pytest.mark.parametrize("node", sorted(NODES))
def test_config_file_holds_exactly_the_schema_parameters(node):
    """config/<file>.yaml has a value of the schema's type for each parameter, and no other.

    The rig's ``lqg.*`` are the controller's parameters of the same names (its schema says).
    """
    schema = node_schema(node)
    values = load_config(NODES[node], node)
    own = {name: v for name, v in values.items() if not name.startswith("lqg.")}
    assert list(own) == list(schema.rules)
    for name, value in own.items():
        assert schema.rules[name].problem(value) == "", (name, value)
    controller = node_schema("controller")
    for name, value in values.items():
        if name.startswith("lqg."):
            assert node == "rig" and name[len("lqg."):] in controller, name
            assert controller.rules[name[len("lqg."):]].problem(value) == "", name


@pytest.mark.parametrize("node", sorted(NODES))
def test_every_parameter_has_a_unit_and_every_named_check_exists(node):
    """Each description gives its unit ``(...)``; each ``(check: name)`` is a function."""
    source = "\n".join(p.read_text() for p in (*REPO.glob("emps_control/**/*.py"),
                                                *REPO.glob("emps_plant_sim/*.py")))
    for rule in node_schema(node).rules.values():
        units = [group for group in re.findall(r"\(([^()]+)\)", rule.description)
                 if not group.startswith("check: ")]
        assert units, rule.name
        for check in re.findall(r"\(check: (\w+)\)", rule.description):
            assert f"def {check}(" in source, (rule.name, check)


def test_choices_are_the_ones_the_code_dispatches_on():
    """The schema's ``one_of<>`` lists are the names the code knows."""
    assert node_schema("controller").rules["compensation"].choices() == tuple(compensation.NAMES)
    assert node_schema("reference_generator").rules["profile"].choices() == PROFILE_NAMES
    assert node_schema("plant_sim").rules["timing_mode"].choices() == plant_loop.TIMING_MODES


def test_a_malformed_schema_is_refused_at_load(tmp_path):
    """A typo in a schema (validator, a number YAML reads as text) is an error, not a no-op."""
    for body in ("x: {type: double, description: d, validation: {gt: [0.0]}}",
                 "x: {type: double, description: d, validation: {bounds<>: [1.0, 1.0e5]}}",
                 "x: {type: float, description: d}",
                 "x: {type: double, description: d, default: 1.0}"):
        path = tmp_path / "n.yaml"
        path.write_text(f"n:\n  {body}\n")
        with pytest.raises(SchemaError):
            Schema.load(path)


def test_rule_checks_type_and_validators():
    """Integers count as doubles (not bools); each validator refuses what it names."""
    rule = Rule("x", "double", "d (s)", True, (("gt<>", (0.0,)), ("lt_eq<>", (2.0,))))
    assert rule.problem(1) == "" and rule.coerce(1) == 1.0 and isinstance(rule.coerce(1), float)
    assert rule.problem(True) == "must be a finite number"
    assert rule.problem(math.nan) == "must be a finite number"
    assert rule.problem(0.0) == "must be > 0"
    assert rule.problem(2.5) == "must be <= 2"
    assert rule.interval() == (0.0, 2.0)
    assert Rule("n", "int", "d (-)", True, (("bounds<>", (0, 3)),)).problem(1.0) == \
        "must be an integer"


# -- the nodes' declarations ------------------------------------------------------------------


@pytest.mark.ros
@pytest.mark.parametrize("node", ["plant_sim", "controller", "reference_generator", "recorder"])
def test_node_declares_the_schema_with_its_descriptors_and_the_config_values(
        node, rclpy_context, tmp_path):
    """Both ways: every declared parameter is in the schema and config, and vice versa."""
    from rclpy.parameter import Parameter

    schema = node_schema(node)
    config = load_config(NODES[node], node)
    instance = _start(node, rclpy_context, tmp_path)
    try:
        declared = set(instance._parameters) - FRAMEWORK
        assert declared == set(schema.rules) == set(config)
        types = {"bool": Parameter.Type.BOOL, "int": Parameter.Type.INTEGER,
                 "double": Parameter.Type.DOUBLE, "string": Parameter.Type.STRING,
                 "string_array": Parameter.Type.STRING_ARRAY}
        for name, rule in schema.rules.items():
            parameter = instance.get_parameter(name)
            d = instance.describe_parameter(name)
            assert parameter.type_ == types[rule.type], name
            if name != "output_dir":
                assert parameter.value == rule.coerce(config[name]) or \
                    list(parameter.value) == config[name], name
            assert (d.description, d.read_only, d.additional_constraints) == \
                (rule.description, rule.read_only, rule.constraints()), name
            ranges = list(d.floating_point_range) + list(d.integer_range)
            interval = rule.interval()
            if name in NARROWED:
                low, high = ranges[0].from_value, ranges[0].to_value
                assert interval is None or interval[0] <= low <= high <= interval[1], name
            elif interval is None:
                assert ranges == [], name
            else:
                low, high = ranges[0].from_value, ranges[0].to_value
                assert (low, high) == interval or (rule.type == "int"
                                                   and math.isinf(interval[1])), name
    finally:
        _stop(instance)


# -- bad values: the node and the offline loader refuse them alike ----------------------------


def _plant_flat(**changes) -> dict:
    flat = load_plant_params().to_dict()
    flat.update(changes)
    return flat


@pytest.mark.ros
def test_strict_bound_refused_by_param_set_and_offline_with_the_same_message(
        rclpy_context, tmp_path):
    """``friction_model.adaptation_window = 0`` (``gt<>: 0``): one message from both."""
    from rclpy.parameter import Parameter

    flat = dict(load_config("controller", "controller"),
                **{"friction_model.adaptation_window": 0.0})
    with pytest.raises(ValueError) as offline:
        FrictionModelParams.from_dict(flat)
    instance = _start("controller", rclpy_context, tmp_path)
    try:
        before = instance.get_parameter("friction_model.adaptation_window").value
        result, = instance.set_parameters([Parameter("friction_model.adaptation_window",
                                                     value=0.0)])
        assert not result.successful
        assert result.reason == str(offline.value) == (
            "controller parameter 'friction_model.adaptation_window' = 0.0: must be > 0")
        assert instance.get_parameter("friction_model.adaptation_window").value == before
    finally:
        _stop(instance)


@pytest.mark.ros
def test_unknown_choice_refused_by_the_schema_check(rclpy_context, tmp_path):
    """``compensation = bogus`` (``one_of<>``; no range can say it): refused, nothing changed."""
    from rclpy.parameter import Parameter

    instance = _start("controller", rclpy_context, tmp_path)
    try:
        result, = instance.set_parameters([Parameter("compensation", value="bogus")])
        assert not result.successful
        assert result.reason == ("controller parameter 'compensation' = 'bogus': must be one "
                                 "of: none, linear, injected, feedforward, switched")
        assert instance.get_parameter("compensation").value == "injected"
        assert instance.controller.compensation == "injected"
    finally:
        _stop(instance)


@pytest.mark.ros
def test_reference_value_refused_alike_by_param_set_and_build_profile(rclpy_context, tmp_path):
    """``distance = 0`` is refused by the node's on-set check and offline, in the same words."""
    from rclpy.parameter import Parameter

    with pytest.raises(ReferenceParamError) as offline:
        build_profile(None, dict(load_config("reference", "reference_generator"), distance=0.0))
    instance = _start("reference_generator", rclpy_context, tmp_path)
    try:
        result, = instance.set_parameters([Parameter("distance", value=0.0)])
        assert not result.successful and result.reason == str(offline.value)
        assert "'distance' = 0.0: must be > 0" in result.reason
    finally:
        _stop(instance)


@pytest.mark.ros
def test_closed_bound_refused_by_param_set_and_offline(rclpy_context, tmp_path):
    """Out of ``bounds<>`` (descriptor range): rclpy refuses before the callbacks, with the range.

    The wording differs (rclpy's range check comes first), the rule is the schema's.
    """
    from rclpy.parameter import Parameter

    flat = dict(load_config("controller", "controller"), disturbance_bandwidth_scale=50.0)
    with pytest.raises(ValueError, match=r"'disturbance_bandwidth_scale' = 50.0: "
                                         r"must be in \[0.01, 20\]"):
        DesignSettings.from_dict(flat)
    instance = _start("controller", rclpy_context, tmp_path)
    try:
        result, = instance.set_parameters([Parameter("disturbance_bandwidth_scale", value=50.0)])
        assert not result.successful
        assert "disturbance_bandwidth_scale" in result.reason and "Max: 20.0" in result.reason
    finally:
        _stop(instance)


@pytest.mark.ros
def test_start_value_breaking_the_schema_refused_with_the_offline_message(rclpy_context,
                                                                          tmp_path):
    """``-p coupling.stiffness:=0.0``: the plant does not start, saying what PlantParams says.

    The descriptor once allowed 0 while PlantParams required > 0; both are the schema now.
    """
    from rclpy.exceptions import InvalidParameterValueException

    with pytest.raises(PlantParamError) as offline:
        PlantParams.from_dict(_plant_flat(**{"coupling.stiffness": 0.0}))
    assert str(offline.value) == "plant parameter 'coupling.stiffness' = 0.0: must be > 0"
    with pytest.raises(InvalidParameterValueException) as started:
        _start("plant_sim", rclpy_context, tmp_path, [("coupling.stiffness", 0.0)])
    assert str(offline.value) in str(started.value)
    with pytest.raises(InvalidParameterValueException,
                       match="'timing_mode' = 'fast': must be one of: lockstep, realtime"):
        _start("plant_sim", rclpy_context, tmp_path, [("timing_mode", "fast")])


@pytest.mark.ros
def test_an_integer_is_accepted_for_a_double(rclpy_context, tmp_path):
    """``-p x:=1`` and ``ros2 param set N x 1`` give the double 1.0; offline too."""
    from rclpy.parameter import Parameter

    instance = _start("controller", rclpy_context, tmp_path,
                      [("disturbance_bandwidth_scale", 1), ("limits.travel", 1)])
    try:
        assert instance.get_parameter("limits.travel").value == 1.0
        assert instance.get_parameter("limits.travel").type_ == Parameter.Type.DOUBLE
        result, = instance.set_parameters([Parameter("disturbance_bandwidth_scale", value=2)])
        assert result.successful, result.reason
        value = instance.get_parameter("disturbance_bandwidth_scale").value
        assert value == 2.0 and isinstance(value, float)
        assert instance._flat["disturbance_bandwidth_scale"] == 2.0
    finally:
        _stop(instance)
    params = PlantParams.from_dict(_plant_flat(**{"coupling.stiffness": 6}))
    assert params.stiffness == 6.0 and isinstance(params.stiffness, float)


@pytest.mark.ros
def test_plant_applies_an_accepted_run_time_parameter_after_the_checks(rclpy_context, tmp_path):
    """Post-set applies what on-set accepted; a refused value changes nothing."""
    from rclpy.parameter import Parameter

    instance = _start("plant_sim", rclpy_context, tmp_path)
    try:
        result, = instance.set_parameters([Parameter("command_timeout", value=0.01)])
        assert result.successful and instance.loop.command_timeout == 0.01
        result, = instance.set_parameters([Parameter("disturbance.step_time", value=-1.0)])
        assert not result.successful and "disturbance.step_time" in result.reason
        assert instance.loop.load.time == 0.0
    finally:
        _stop(instance)



def test_parameter_reference_doc_is_generated_from_the_schemas(tmp_path, capsys):
    """doc/parameters.md is what emps_parameter_doc writes; a stale one fails --check."""
    from emps_control import parameter_doc

    assert parameter_doc.main(["--check"]) == 0, "doc/parameters.md is stale: run " \
        "python -m emps_control.parameter_doc"
    stale = tmp_path / "parameters.md"
    stale.write_text(parameter_doc.DOC.read_text().replace("must be > 0", "must be >= 0", 1))
    assert parameter_doc.main(["--check", "--output", str(stale)]) == 1
    assert "stale" in capsys.readouterr().err
    for node in NODES:
        for name, rule in node_schema(node).rules.items():
            assert f"| `{name}` | {rule.type} |" in parameter_doc.DOC.read_text(), name


def test_the_parameter_doc_is_not_written_where_no_doc_folder_is(tmp_path, capsys):
    """Outside a checkout (an install has no doc/) it says so and writes nothing."""
    from emps_control import parameter_doc

    target = tmp_path / "no_doc" / "parameters.md"
    assert parameter_doc.main(["--output", str(target)]) == 2
    assert "give --output" in capsys.readouterr().err and not target.parent.exists()

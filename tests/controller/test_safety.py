# Every branch of the setpoint check (non-finite, cone margin, force limits) and the rounding to the wire.
import math

import numpy as np
import pytest

from controller.safety import Fault, quantize, setpoint_problems, wire_resolution_n
from hand_protocol import ControllerStatus, EncodeError, ForceSetpoint, database, dbc_path, decode, encode

MARGIN = 0.25          # exact in binary, so "at the limit" is exact
MAX_NORMAL = 25.0
MAX_TANGENTIAL = 25.0


def _problems(setpoints, mu=0.5, margin=MARGIN):
    setpoints = np.array(setpoints, float)
    mu = np.full(len(setpoints), mu) if np.isscalar(mu) else np.array(mu, float)
    return setpoint_problems(setpoints, mu, margin, MAX_NORMAL, MAX_TANGENTIAL)


def _good(fingers=4):
    """Setpoints well inside every check: mu 0.5, normal 4 N, |ct| 1 N, margin 1 N."""
    return [[4.0, 0.6, -0.8] for _ in range(fingers)]


def test_valid_setpoints_have_no_problems():
    assert _problems(_good()) == []


# non-finite -------------------------------------------------------------

@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf], ids=["nan", "+inf", "-inf"])
@pytest.mark.parametrize("finger", [0, 3])
@pytest.mark.parametrize("component", [0, 1, 2], ids=["normal", "tangent1", "tangent2"])
def test_a_non_finite_component_is_refused(value, finger, component):
    setpoints = _good()
    setpoints[finger][component] = value
    assert _problems(setpoints) == ["non-finite setpoint"]


def test_nan_is_refused_even_though_it_passes_every_comparison():
    # NaN < margin, NaN > limit are all False: only the finiteness check can see it
    assert _problems([[math.nan, math.nan, math.nan]]) == ["non-finite setpoint"]


def test_non_finite_is_the_only_problem_named_when_others_exist_too():
    assert _problems([[30.0, 0.0, 0.0], [1.0, 5.0, 0.0], [math.inf, 0.0, 0.0]]) == ["non-finite setpoint"]


# cone margin: mu c1 - |(c2, c3)| >= margin, with a 1e-12 tolerance -------------

def test_cone_margin_exactly_at_the_limit_passes():
    # 0.5 * 2.0 - 0.75 = 0.25 exactly
    assert _problems([[2.0, 0.75, 0.0]]) == []
    assert _problems([[2.0, 0.0, -0.75]]) == []


def test_cone_margin_at_the_limit_through_both_tangents_passes():
    # hypot(0.375, 0.5) = 0.625 exactly; 0.5 * 1.75 - 0.625 = 0.25
    assert _problems([[1.75, 0.375, -0.5]]) == []


def test_cone_margin_below_the_limit_within_the_tolerance_passes():
    assert _problems([[2.0, 0.75 + 5e-13, 0.0]]) == []


def test_cone_margin_exactly_at_the_tolerance_edge_passes():
    # mu 1, no tangential force: the cone margin is the normal force, here exactly margin - 1e-12
    edge = MARGIN - 1e-12
    assert _problems([[edge, 0.0, 0.0]], mu=1.0) == []
    assert _problems([[np.nextafter(edge, 0.0), 0.0, 0.0]], mu=1.0) == ["finger 0: cone margin 0.2500 N < 0.25 N"]


def test_cone_margin_just_below_the_limit_is_refused():
    assert _problems([[2.0, 0.75 + 1e-9, 0.0]]) == ["finger 0: cone margin 0.2500 N < 0.25 N"]
    assert _problems([[2.0, 0.0, -0.75 - 1e-9]]) == ["finger 0: cone margin 0.2500 N < 0.25 N"]


def test_cone_margin_above_the_limit_passes():
    assert _problems([[2.0, 0.5, 0.0]]) == []


def test_cone_margin_uses_each_fingers_own_mu():
    setpoints = [[2.0, 0.5, 0.0], [2.0, 0.5, 0.0]]
    # finger 0: 0.8 * 2 - 0.5 = 1.1; finger 1: 0.2 * 2 - 0.5 = -0.1
    assert _problems(setpoints, mu=[0.8, 0.2]) == ["finger 1: cone margin -0.1000 N < 0.25 N"]


def test_a_negative_normal_force_is_outside_the_cone():
    assert _problems([[-1.0, 0.0, 0.0]]) == ["finger 0: cone margin -0.5000 N < 0.25 N"]


def test_a_force_on_the_cone_boundary_is_refused_for_a_positive_margin():
    # the optimizer's open cone allows margin 0 but what is sent needs the configured margin
    assert _problems([[2.0, 1.0, 0.0]]) == ["finger 0: cone margin 0.0000 N < 0.25 N"]


# force limits -------------------------------------------------------------

def test_normal_force_at_the_limit_passes():
    assert _problems([[MAX_NORMAL, 0.0, 0.0]]) == []


def test_normal_force_above_the_limit_is_refused():
    assert _problems([[25.001, 0.0, 0.0]]) == ["finger 0: normal 25.001 N > 25.0 N"]


@pytest.mark.parametrize("component", [1, 2], ids=["tangent1", "tangent2"])
@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["positive", "negative"])
def test_tangential_force_above_the_limit_is_refused(component, sign):
    setpoint = [20.0, 0.0, 0.0]            # mu 2: cone margin 40 - 25.001 > 0, normal within its limit
    setpoint[component] = sign * 25.001
    assert _problems([setpoint], mu=2.0) == ["finger 0: tangential force above 25.0 N"]


@pytest.mark.parametrize("component", [1, 2], ids=["tangent1", "tangent2"])
@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["positive", "negative"])
def test_tangential_force_at_the_limit_passes(component, sign):
    setpoint = [20.0, 0.0, 0.0]
    setpoint[component] = sign * MAX_TANGENTIAL
    assert _problems([setpoint], mu=2.0) == []


def test_tangential_limit_applies_per_component_not_to_the_magnitude():
    # |(25, 25)| = 35.4 N, but each component is within the limit
    assert _problems([[20.0, 25.0, -25.0]], mu=2.0) == []


# several problems ------------------------------------------------------------

def test_several_problems_name_the_right_fingers_in_check_order():
    setpoints = [[4.0, 0.0, 0.0],           # finger 0: fine
                 [1.0, 0.5, 0.0],           # finger 1: cone margin 0.5 - 0.5 = 0
                 [26.0, 0.0, 0.0],          # finger 2: normal limit
                 [20.0, 0.0, -30.0]]        # finger 3: cone (10 - 30) and tangential limit
    assert _problems(setpoints) == ["finger 1: cone margin 0.0000 N < 0.25 N",
                                    "finger 3: cone margin -20.0000 N < 0.25 N",
                                    "finger 2: normal 26.000 N > 25.0 N",
                                    "finger 3: tangential force above 25.0 N"]


def test_one_finger_can_break_every_check_at_once():
    assert _problems([[4.0, 0.0, 0.0], [30.0, 0.0, 40.0]]) == [
        "finger 1: cone margin -25.0000 N < 0.25 N", "finger 1: normal 30.000 N > 25.0 N",
        "finger 1: tangential force above 25.0 N"]


# the wire resolution and quantize ------------------------------------------

def test_wire_resolution_is_the_dbc_setpoint_scale_of_every_finger():
    assert wire_resolution_n() == 0.001
    setpoint_messages = [message for message in database().messages if message.name.endswith("_SETPOINT")]
    assert len(setpoint_messages) == 8
    for message in setpoint_messages:
        scales = {signal.scale for signal in message.signals if signal.name.startswith("Setpoint")}
        assert scales == {wire_resolution_n()}, message.name


def test_quantize_rounds_to_the_nearest_step():
    resolution = wire_resolution_n()
    rounded = quantize(np.array([[3.14159, 0.00049, -0.00051], [2.0004, -3.14159, 0.0]]), resolution)
    np.testing.assert_array_equal(rounded, np.array([[3142, 0, -1], [2000, -3142, 0]]) * resolution)
    assert rounded[0, 0] == 3.142 and rounded[1, 0] == 2.0 and rounded[1, 1] == -3.142


def test_quantize_keeps_values_already_on_the_grid():
    resolution = wire_resolution_n()
    on_grid = np.array([[3872, 122, 1220], [5660, 415, -1720]]) * resolution
    np.testing.assert_array_equal(quantize(on_grid, resolution), on_grid)
    values = np.random.default_rng(3).uniform(-25.0, 25.0, (50, 3))
    once = quantize(values, resolution)
    np.testing.assert_array_equal(quantize(once, resolution), once)


def test_quantize_ties_go_to_the_even_step_for_both_signs():
    # half a step: 0.5 -> 0, 1.5 -> 2, 2.5 -> 2 (numpy's round half to even), mirrored for negatives
    rounded = quantize(np.array([[0.0005, 0.0015, 0.0025], [-0.0005, -0.0015, -0.0025]]), wire_resolution_n())
    np.testing.assert_array_equal(rounded, np.array([[0.0, 0.002, 0.002], [-0.0, -0.002, -0.002]]))


def test_quantize_exact_ties_on_a_binary_resolution():
    rounded = quantize(np.array([[0.25, 0.75, 1.25], [-0.25, -0.75, -1.25]]), 0.5)
    np.testing.assert_array_equal(rounded, np.array([[0.0, 1.0, 1.0], [-0.0, -1.0, -1.0]]))


def test_quantize_keeps_the_shape_and_does_not_touch_its_input():
    values = np.array([[1.23456, -0.00049, 7.0], [0.1, 0.2, 0.3], [9.9999, -9.9999, 0.0]])
    copy = values.copy()
    rounded = quantize(values, wire_resolution_n())
    assert rounded.shape == (3, 3)
    np.testing.assert_array_equal(values, copy)


def test_quantized_values_are_exactly_what_the_wire_carries():
    """The checked numbers are the numbers sent: quantize agrees with an encode/decode round trip,
    ties and negative values included."""
    resolution = wire_resolution_n()
    rng = np.random.default_rng(7)
    ties = (np.concatenate([np.arange(-200, 200), rng.integers(-25000, 25000, 500)]) + 0.5) * resolution
    values = np.concatenate([rng.uniform(-25.0, 25.0, 500), ties])
    for value in values:
        setpoint = np.array([[abs(value), value, -value]])
        sent = decode(*encode(ForceSetpoint(1, 0, *(float(v) for v in setpoint[0]))))
        np.testing.assert_array_equal(quantize(setpoint, resolution)[0], [sent.normal, sent.tangent1, sent.tangent2])



@pytest.mark.parametrize("flag", [*Fault, Fault(sum(Fault))], ids=lambda flag: str(int(flag)))
def test_every_fault_flag_travels_in_the_status_frame_as_cantools_reads_it(flag):
    """Each Fault bit, and all of them with the overrun count at its cap (63), round-trip through the
    codec, and cantools decodes the same StatusFaults from the bytes; a bit beyond the field is refused."""
    import cantools

    status = ControllerStatus(7, 3, 63, int(flag), 27.94, 0b0100)
    frame_id, data = encode(status)
    assert decode(frame_id, data) == status
    reference = cantools.database.load_file(dbc_path()).get_message_by_frame_id(frame_id).decode(data)
    assert reference["StatusFaults"] == int(flag) and reference["StatusOverruns"] == 63
    assert reference["StatusLostFingers"] == 0b0100
    with pytest.raises(EncodeError):
        encode(ControllerStatus(7, 3, 0, 2 * max(Fault), 27.94))

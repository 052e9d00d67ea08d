import numpy as np

from mhtrack.config import Config, from_dict
from mhtrack.robustness.fusion import colour_usability, flow_usability, modality_weights

F = Config().fusion


def test_flow_usability_rules_of_the_thesis():
    pos = np.array([[1.0, 1.0, 0], [1.3, 1.0, 0], [4.0, 4.0, 0]])
    vel = np.array([[0.5, 0.0, 0], [0.5, 0.05, 0], [0.01, 0.0, 0]])
    assert flow_usability(2, pos, vel, F) == "bad"        # slower than V_st = 25 mm/s
    assert flow_usability(0, pos, vel, F) == "bad"        # neighbour within 0.5 m, heading within 25°
    vel[1] = [-0.5, 0.0, 0]
    assert flow_usability(0, pos, vel, F) == "good"       # neighbour walks the other way
    vel[1] = [0.0, 0.0, 0]
    assert flow_usability(0, pos, vel, F) == "good"       # a standing neighbour has no flow
    pos[1] = [1.6, 1.0, 0]
    vel[1] = [0.5, 0.0, 0]
    assert flow_usability(0, pos, vel, F) == "good"       # farther than d_min
    t = from_dict({"fusion": {"classes": "ternary"}}).fusion
    assert flow_usability(0, pos, np.array([[0.04, 0, 0], [0, 0, 0], [0, 0, 0]]), t) == "ok"


def test_colour_usability_and_rule_table():
    assert colour_usability(["good", "good", "insufficient"], F) == "good"
    assert colour_usability(["insufficient", "saturated", "good"], F) == "bad"
    assert colour_usability([], F) == "good"
    assert modality_weights("good", "good", F) == (0.8, 0.2)
    assert modality_weights("bad", "good", F) == (0.0, 1.0)
    assert modality_weights("bad", "bad", F) == (0.0, 0.0)
    assert modality_weights("bad", "bad", F, flow_enabled=False) == (1.0, 0.0)
    off = from_dict({"fusion": {"enabled": False, "fixed_w_colour": 0.6, "fixed_w_flow": 0.4}}).fusion
    assert modality_weights("bad", "bad", off) == (0.6, 0.4)
    t = from_dict({"fusion": {"classes": "ternary"}}).fusion
    assert modality_weights("ok", "ok", t) == (0.7, 0.3) and modality_weights("good", "ok", t) == (0.9, 0.1)

"""The trainer's pure pieces that the node tests reach only through timing."""

import pytest

from curla_trainer.errors import ConfigError
from curla_trainer.trainer import SettleGate

pytestmark = pytest.mark.unit


def test_settle_gate_opens_after_the_condition_held_for_settle_s():
    gate = SettleGate(1.0)
    assert not gate.update(False, 0.0)
    assert not gate.update(True, 0.2)       # ready from 0.2 on
    assert not gate.update(True, 1.1)       # 0.9 s
    assert gate.update(True, 1.2)           # 1.0 s: open
    assert gate.update(False, 1.4) and gate.opened   # and it stays open


def test_settle_gate_starts_over_when_the_condition_breaks():
    gate = SettleGate(1.0)
    gate.update(True, 0.0)
    assert not gate.update(False, 0.9)      # an endpoint went away
    assert not gate.update(True, 1.0)
    assert not gate.update(True, 1.9)
    assert gate.update(True, 2.0)


def test_settle_gate_of_zero_opens_at_the_first_ready_and_refuses_negative():
    assert SettleGate(0.0).update(True, 5.0)
    with pytest.raises(ConfigError, match='settle_s must be >= 0'):
        SettleGate(-0.5)

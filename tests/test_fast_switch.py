"""The fast layer's one switch: the environment variable and `enabled()` as a call and a block."""

import os
import subprocess
import sys

import pytest

from tonic_trl import fast


def test_enabled_as_a_block_restores_the_previous_setting():
    before = fast.is_enabled()
    with fast.enabled(not before):
        assert fast.is_enabled() is (not before)
        with fast.enabled(before):
            assert fast.is_enabled() is before
        assert fast.is_enabled() is (not before)
    assert fast.is_enabled() is before


def test_enabled_as_a_call_sets_it_for_the_process():
    before = fast.is_enabled()
    try:
        fast.enabled(False)
        assert not fast.is_enabled()
        fast.enabled(True)
        assert fast.is_enabled()
    finally:
        fast.enabled(before)


def test_enabled_refuses_a_non_bool():
    with pytest.raises(TypeError, match="True or False"):
        fast.enabled("off")


@pytest.mark.parametrize("value, expected", [("0", False), ("off", False), ("1", True), (None, True)])
def test_the_environment_variable(value, expected):
    environment = {key: item for key, item in os.environ.items() if key != "TONIC_TRL_FAST"}
    if value is not None:
        environment["TONIC_TRL_FAST"] = value
    output = subprocess.run([sys.executable, "-c", "import tonic_trl.fast as f; print(f.is_enabled())"],
                            env=environment, capture_output=True, text=True, check=True).stdout
    assert output.strip() == str(expected)

"""Shared fixtures: the default configuration and its nominal model."""
from pathlib import Path

import pytest

from backlash_control.params import load_config

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config' / 'testbench.yaml'


@pytest.fixture(scope='session')
def config():
    return load_config(CONFIG)


@pytest.fixture(scope='session')
def model(config):
    return config.model

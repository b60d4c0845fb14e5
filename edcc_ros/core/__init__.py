"""The pure core: energy observer, EDCC memory and controller, TDPA, environments, plants.

Nothing here imports rclpy; everything takes time and parameters as arguments.
"""

from edcc_ros.core.environments import Environment, make_environment, REGISTRY as ENVIRONMENTS
from edcc_ros.core.memory import ErrorEnergyMemory
from edcc_ros.core.observer import EnergyObserver
from edcc_ros.core.passivation import Guards, METHODS, Passivator, VARIANTS
from edcc_ros.core.scenarios import get_scenario, PAPER_SCENARIOS, Scenario, SCENARIOS
from edcc_ros.core.simulation import simulate, Trajectory

__all__ = [
    'ENVIRONMENTS', 'EnergyObserver', 'Environment', 'ErrorEnergyMemory', 'Guards', 'METHODS',
    'PAPER_SCENARIOS', 'Passivator', 'SCENARIOS', 'Scenario', 'Trajectory', 'VARIANTS',
    'get_scenario', 'make_environment', 'simulate',
]

"""Design with guarantees: the perturbation bounded, gains from the bound, chattering predicted.

The modules: :mod:`~sensorless_ctrl.design.bound` (the perturbation's bound over the uncertainty
box), :mod:`~sensorless_ctrl.design.conditions` (the super-twisting conditions, gains, margins),
:mod:`~sensorless_ctrl.design.chattering` (harmonic balance), :mod:`~sensorless_ctrl.design.core`
(a scenario's design), :mod:`~sensorless_ctrl.design.measure` (chattering measured over drives)
and :mod:`~sensorless_ctrl.design.output` (its files). The defaults every path shares (the
Python API, the ``design`` command, the benchmark) are here, where reading them costs no import.
"""

__all__ = ["DEFAULT_BANDWIDTHS_HZ", "DEFAULT_DT_S", "DEFAULT_MARGIN", "DEFAULT_MASS_SPREAD", "DEFAULT_SAFETY"]

#: The link masses' uncertainty when a scenario says nothing wider: the paper's ±10 % (SPEC §7).
DEFAULT_MASS_SPREAD = 0.10
#: The factor on the sampled maximum (the path's sampling and the runs' distance from the reference).
DEFAULT_SAFETY = 1.2
#: The factor on the bound the designed gains meet Moreno–Osorio's condition with.
DEFAULT_MARGIN = 2.0
#: The reference's sampling for the bound [s].
DEFAULT_DT_S = 1e-3
#: The torque-loop bandwidths the chattering scan runs [Hz].
DEFAULT_BANDWIDTHS_HZ = (20.0, 50.0, 100.0, 200.0, 500.0)

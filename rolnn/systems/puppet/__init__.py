"""The simulated underactuated puppet of Sec. experiments:monkey: the MuJoCo scene (:mod:`~.scene`), its settings
(:mod:`~.config`), the recorded command runs (:mod:`~.data`), the RO-LNN with learned actuation (:mod:`~.training`),
the regulation experiment and the checks of the learned input (:mod:`~.experiments`), rendering (:mod:`~.render`)
and figures (:mod:`~.plots`)."""

from __future__ import annotations

from rolnn.systems.puppet.scene import Puppet, PuppetParams

__all__ = ["Puppet", "PuppetParams"]

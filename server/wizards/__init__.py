"""The calibration wizards of the console: sessions fed from the live stream, saved as versions.

- :mod:`server.wizards.catalog`: per kind: title, simulator scenario per step, options with bounds
- :mod:`server.wizards.tap`: :class:`ChannelTap`, the live frames / estimates from the console's hub
- :mod:`server.wizards.session`: :class:`WizardSession` (feeder thread, compute job, snapshot)
- :mod:`server.wizards.manager`: :class:`WizardManager` (sessions, simulator scenarios, the store)
- :mod:`server.wizards.live`: residuals of the active calibration on the data so far
- :mod:`server.wizards.schemas`: the API's pydantic schemas

The HTTP/websocket routes are :mod:`server.routes.wizards`; the page is ``web/wizards.html``
with its modules in ``web/wizards/``.
"""
from server.wizards.catalog import WIZARD_INFO
from server.wizards.manager import WizardManager
from server.wizards.session import WizardSession

__all__ = ["WIZARD_INFO", "WizardManager", "WizardSession"]

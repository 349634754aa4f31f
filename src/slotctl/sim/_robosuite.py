"""robosuite, imported once with its import-time warnings about optional extras (which slotctl does not use) silenced.

Import this module before any `robosuite` import: `import slotctl.sim._robosuite  # noqa: F401`."""

import logging

logging.disable(logging.WARNING)
try:
    import robosuite  # noqa: F401
finally:
    logging.disable(logging.NOTSET)
logging.getLogger("robosuite_logs").setLevel(logging.ERROR)

"""The visualisation layer: figures, animations and logs (MCAP) of saved run results.
They read :class:`~roboat.model.results.RunResult` objects and never re-run anything."""

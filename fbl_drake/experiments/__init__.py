"""The experiment layer: the typed config, the main job and run folders, evaluation, figures,
the ``analyse`` command and Meshcat animations of tracking runs, offline fitting and the
learned law deployed (:func:`LoadLearnedLaw`, ``fit`` and ``control``)."""

__all__ = ["LoadLearnedLaw"]


def __getattr__(name: str):
    # Imported on first use: ``import fbl_drake.experiments.config`` stays as light as it was.
    if name == "LoadLearnedLaw":
        from fbl_drake.experiments.load_learned_law import LoadLearnedLaw

        return LoadLearnedLaw
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

"""The experiment layer: the typed config, the main job and run folders, evaluation, figures,
the ``analyse`` command and Meshcat animations of tracking runs."""

"""The LeafSystems of fbl-drake: linearizing controllers, the learned correction, sample
sources, the loss logger, the LQR tracking law and references."""

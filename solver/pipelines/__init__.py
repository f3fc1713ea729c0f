"""One pipeline per kind of method: `atlas` (our, atlasnet, dsr) and `tracking`
(nricp, cc). solver.methods picks one; solver.run is the entry point."""

"""How the arms' housings are covered: radii fitted to collision meshes (:mod:`.fit`),
validation against exact mesh distances (:mod:`.validate`) and the named systems
(:mod:`.presets`)."""

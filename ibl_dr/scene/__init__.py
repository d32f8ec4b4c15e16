"""The scene: ``scene.toml`` folders read into frozen dataclasses (:mod:`~ibl_dr.scene.spec`,
its field readers :mod:`~ibl_dr.scene.fields`), the sun's position (:mod:`~ibl_dr.scene.sun`) and
the weather's clearness (:mod:`~ibl_dr.scene.weather`)."""

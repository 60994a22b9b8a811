"""File formats: frame folders and JSON codecs (:mod:`harvest.io.frame`), and plan.json
(:mod:`harvest.io.plan`)."""

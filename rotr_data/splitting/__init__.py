"""Caps and intersection-disjoint splits of the mined events: the settings and the registry table
(:mod:`.config`), the subset-sum behind the split fractions (:mod:`.subset`), the cap and the assignment
(:mod:`.assign`), places shared across maps and strata (:mod:`.places`), the split of a dataset folder
(:mod:`.run`) and the leakage checks (:mod:`.leakage`). The split stage (:mod:`rotr_data.stages.split`) runs
them on the driver."""

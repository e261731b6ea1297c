"""What a build reports about its dataset: the statistics report (:mod:`.statistics`), the behaviour figures
of the traffic (:mod:`.behaviour`) and the dataset card (:mod:`.card`). The stats stage
(:mod:`rotr_data.stages.stats`) writes them."""

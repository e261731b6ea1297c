"""The Rules follower's lane machinery (:mod:`.lanes`) and the route prior built on it (:mod:`.prior`), numpy
only: the rasterize stage computes the route prior columns of the shards with them, and ``rotr_model`` (the
Rules baseline, the models' context inputs) imports them from here."""

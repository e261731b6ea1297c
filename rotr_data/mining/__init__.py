"""Event mining: the events settings (:mod:`.config`), the events table (:mod:`.schema`), state sampling
(:mod:`.sampling`), maneuver labels (:mod:`.maneuver`), traffic-light states (:mod:`.lights`) and the mining of
one log (:mod:`.mine`). The events stage (:mod:`rotr_data.stages.events`) maps it over the logs."""

# ScenarioNet scenario pickles (nuScenes, Waymo, nuPlan, Argoverse 2, MetaDrive converted to one schema), single
# files or dataset folders with dataset_summary.pkl / dataset_mapping.pkl. The licence of each log is that of its
# source dataset (metadata.dataset, see rotr_data.adapters.scenarionet.LICENCES); this tag is the fallback.
recipe_version: 1
name: scenarionet
source_type: scenarionet
licence: "per source dataset (nuScenes: CC BY-NC-SA 4.0 nuScenes Terms of Use; non-commercial)"
provenance: "ScenarioNet conversion"

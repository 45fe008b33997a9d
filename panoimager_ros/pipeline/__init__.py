"""The orchestration above the stages: the pipeline run, the pose pass, the self-check, the map product."""

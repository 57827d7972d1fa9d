# `python -m experiments.recipe_screen [candidates=[baseline,small_batch]] [seeds=[0,1]] [jobs=2]`:
# training recipes screened on tuning episodes (docs/algorithms.md). Every field is documented in
# its schema, uavbls/study/config.py: RecipeScreenConfig; the candidates are the script's CANDIDATES.
defaults:
  - recipe_screen_schema
  - _self_

out: experiments/results/recipe_screen.json  # relative to the folder it is started in (the clone)

hydra:
  run:
    dir: ${work_dir}
  output_subdir: null
  job:
    chdir: false

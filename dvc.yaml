# The lfo pipeline.  `dvc repro` rebuilds everything; `dvc dag` shows the graph.
# Each stage runs its stages/ script (a thin wrapper of `lfo <stage>`); deps list the
# lfo modules it imports, params the keys it reads.  Metrics files hold the headline
# numbers (the README's table); the detail (per controller, per mission, histories) is
# in the */detail.json outputs beside them: uncached like the metrics, so versioned by
# git in every experiment's commit, but not flattened into `dvc metrics show`.
stages:
  simulate:
    cmd: python stages/simulate.py
    deps:
      - stages/simulate.py
      - lfo/__init__.py
      - lfo/config.py
      - lfo/errors.py
      - lfo/io/__init__.py
      - lfo/io/atomic.py
      - lfo/io/catalog.py
      - lfo/io/episodes.py
      - lfo/io/files.py
      - lfo/io/mcapfile.py
      - lfo/io/messages.py
      - lfo/io/protowire.py
      - lfo/io/reports.py
      - lfo/parallel.py
      - lfo/pipeline/__init__.py
      - lfo/pipeline/command.py
      - lfo/pipeline/commands/__init__.py
      - lfo/pipeline/commands/simulate.py
      - lfo/pipeline/tracking.py
      - lfo/world/__init__.py
      - lfo/world/controllers/__init__.py
      - lfo/world/controllers/base.py
      - lfo/world/controllers/blocking.py
      - lfo/world/controllers/circle.py
      - lfo/world/controllers/cyclic_pursuit.py
      - lfo/world/controllers/leader_follower.py
      - lfo/world/controllers/star.py
      - lfo/world/controllers/wedge.py
      - lfo/world/demonstrations.py
      - lfo/world/expert.py
      - lfo/world/intruders.py
      - lfo/world/kernels.py
      - lfo/world/mission.py
      - lfo/world/policies.py
      - lfo/world/robot.py
    params:
      - seed
      - arena
      - robot
      - barrier
      - team
      - regions
      - intruders
      - controllers
      - expert
      - noise
      - mission
      - recording
    outs:
      - data/episodes
    metrics:
      - reports/simulate/metrics.json:
          cache: false

  extract:
    cmd: python stages/extract.py
    deps:
      - stages/extract.py
      - data/episodes
      - lfo/__init__.py
      - lfo/config.py
      - lfo/errors.py
      - lfo/io/__init__.py
      - lfo/io/atomic.py
      - lfo/io/catalog.py
      - lfo/io/episodes.py
      - lfo/io/extraction.py
      - lfo/io/files.py
      - lfo/io/mcapfile.py
      - lfo/io/messages.py
      - lfo/io/protowire.py
      - lfo/io/reports.py
      - lfo/io/schema.py
      - lfo/io/tables.py
      - lfo/parallel.py
      - lfo/pipeline/__init__.py
      - lfo/pipeline/command.py
      - lfo/pipeline/commands/__init__.py
      - lfo/pipeline/commands/extract.py
      - lfo/pipeline/tracking.py
      - lfo/world/__init__.py
      - lfo/world/controllers/__init__.py
      - lfo/world/controllers/base.py
      - lfo/world/controllers/blocking.py
      - lfo/world/controllers/circle.py
      - lfo/world/controllers/cyclic_pursuit.py
      - lfo/world/controllers/leader_follower.py
      - lfo/world/controllers/star.py
      - lfo/world/controllers/wedge.py
      - lfo/world/expert.py
      - lfo/world/intruders.py
      - lfo/world/kernels.py
      - lfo/world/mission.py
      - lfo/world/policies.py
      - lfo/world/robot.py
    params:
      - seed
      - arena
      - robot
      - barrier
      - team
      - regions
      - intruders
      - controllers
      - expert
      - noise
      - mission
      - recording
    outs:
      - data/observations
    metrics:
      - reports/extract/metrics.json:
          cache: false

  label:
    cmd: python stages/label.py
    deps:
      - stages/label.py
      - data/observations
      - lfo/__init__.py
      - lfo/config.py
      - lfo/errors.py
      - lfo/evaluation/__init__.py
      - lfo/evaluation/metrics.py
      - lfo/evaluation/plots.py
      - lfo/inference/__init__.py
      - lfo/inference/fused.py
      - lfo/inference/imm.py
      - lfo/inference/labelling.py
      - lfo/inference/linalg.py
      - lfo/inference/safety.py
      - lfo/io/__init__.py
      - lfo/io/atomic.py
      - lfo/io/catalog.py
      - lfo/io/figures.py
      - lfo/io/files.py
      - lfo/io/reports.py
      - lfo/io/schema.py
      - lfo/io/tables.py
      - lfo/parallel.py
      - lfo/pipeline/__init__.py
      - lfo/pipeline/command.py
      - lfo/pipeline/commands/__init__.py
      - lfo/pipeline/commands/label.py
      - lfo/pipeline/tracking.py
      - lfo/world/__init__.py
      - lfo/world/controllers/__init__.py
      - lfo/world/controllers/base.py
      - lfo/world/controllers/blocking.py
      - lfo/world/controllers/circle.py
      - lfo/world/controllers/cyclic_pursuit.py
      - lfo/world/controllers/leader_follower.py
      - lfo/world/controllers/star.py
      - lfo/world/controllers/wedge.py
      - lfo/world/expert.py
      - lfo/world/intruders.py
      - lfo/world/kernels.py
      - lfo/world/mission.py
      - lfo/world/policies.py
      - lfo/world/robot.py
    params:
      - robot
      - barrier
      - team
      - intruders
      - controllers
      - regions
      - noise
      - imm
    outs:
      - data/labels
      # per-controller recall, counts, confusion: in git beside the metrics, not DVC metrics
      - reports/label/detail.json:
          cache: false
    metrics:
      - reports/label/metrics.json:
          cache: false
    plots:
      - reports/label/inference.png:
          cache: false
      - reports/label/timeline.png:
          cache: false

  validate:
    cmd: python stages/validate.py
    deps:
      - stages/validate.py
      - lfo/__init__.py
      - lfo/config.py
      - lfo/errors.py
      - lfo/evaluation/__init__.py
      - lfo/evaluation/metrics.py
      - lfo/evaluation/plots.py
      - lfo/inference/__init__.py
      - lfo/inference/fused.py
      - lfo/inference/imm.py
      - lfo/inference/labelling.py
      - lfo/inference/linalg.py
      - lfo/inference/safety.py
      - lfo/inference/validation.py
      - lfo/io/__init__.py
      - lfo/io/atomic.py
      - lfo/io/catalog.py
      - lfo/io/figures.py
      - lfo/io/files.py
      - lfo/io/reports.py
      - lfo/io/schema.py
      - lfo/io/tables.py
      - lfo/parallel.py
      - lfo/pipeline/__init__.py
      - lfo/pipeline/command.py
      - lfo/pipeline/commands/__init__.py
      - lfo/pipeline/commands/validate.py
      - lfo/pipeline/tracking.py
      - lfo/world/__init__.py
      - lfo/world/controllers/__init__.py
      - lfo/world/controllers/base.py
      - lfo/world/controllers/blocking.py
      - lfo/world/controllers/circle.py
      - lfo/world/controllers/cyclic_pursuit.py
      - lfo/world/controllers/leader_follower.py
      - lfo/world/controllers/star.py
      - lfo/world/controllers/wedge.py
      - lfo/world/expert.py
      - lfo/world/intruders.py
      - lfo/world/kernels.py
      - lfo/world/mission.py
      - lfo/world/policies.py
      - lfo/world/robot.py
    params:
      - seed
      - arena
      - robot
      - barrier
      - team
      - regions
      - intruders
      - controllers
      - noise
      - imm
      - validation
    metrics:
      - reports/validation/metrics.json:
          cache: false
    plots:
      - reports/validation/timeline.png:
          cache: false
      - reports/validation/sweep_min_sojourn.png:
          cache: false
      - reports/validation/sweep_sigma_z.png:
          cache: false

  train_gt:
    cmd: python stages/train.py --variant gt
    deps:
      - stages/train.py
      - data/observations
      - lfo/__init__.py
      - lfo/config.py
      - lfo/errors.py
      - lfo/evaluation/__init__.py
      - lfo/evaluation/metrics.py
      - lfo/evaluation/plots.py
      - lfo/inference/__init__.py
      - lfo/inference/fused.py
      - lfo/inference/imm.py
      - lfo/inference/labelling.py
      - lfo/inference/linalg.py
      - lfo/inference/safety.py
      - lfo/io/__init__.py
      - lfo/io/atomic.py
      - lfo/io/catalog.py
      - lfo/io/figures.py
      - lfo/io/files.py
      - lfo/io/policy_file.py
      - lfo/io/reports.py
      - lfo/io/schema.py
      - lfo/io/tables.py
      - lfo/learning/__init__.py
      - lfo/learning/datasets.py
      - lfo/learning/imitator.py
      - lfo/learning/serving.py
      - lfo/parallel.py
      - lfo/pipeline/__init__.py
      - lfo/pipeline/command.py
      - lfo/pipeline/commands/__init__.py
      - lfo/pipeline/commands/train.py
      - lfo/pipeline/tracking.py
      - lfo/world/__init__.py
      - lfo/world/controllers/__init__.py
      - lfo/world/controllers/base.py
      - lfo/world/controllers/blocking.py
      - lfo/world/controllers/circle.py
      - lfo/world/controllers/cyclic_pursuit.py
      - lfo/world/controllers/leader_follower.py
      - lfo/world/controllers/star.py
      - lfo/world/controllers/wedge.py
      - lfo/world/expert.py
      - lfo/world/intruders.py
      - lfo/world/kernels.py
      - lfo/world/mission.py
      - lfo/world/policies.py
      - lfo/world/robot.py
    params:
      - team
      - intruders
      - train
    outs:
      - data/models/gt
      - reports/train/gt_detail.json:
          cache: false
    metrics:
      - reports/train/gt.json:
          cache: false
    plots:
      - reports/train/gt_curve.png:
          cache: false

  train_imm:
    cmd: python stages/train.py --variant imm
    deps:
      - stages/train.py
      - data/observations
      - data/labels
      - lfo/__init__.py
      - lfo/config.py
      - lfo/errors.py
      - lfo/evaluation/__init__.py
      - lfo/evaluation/metrics.py
      - lfo/evaluation/plots.py
      - lfo/inference/__init__.py
      - lfo/inference/fused.py
      - lfo/inference/imm.py
      - lfo/inference/labelling.py
      - lfo/inference/linalg.py
      - lfo/inference/safety.py
      - lfo/io/__init__.py
      - lfo/io/atomic.py
      - lfo/io/catalog.py
      - lfo/io/figures.py
      - lfo/io/files.py
      - lfo/io/policy_file.py
      - lfo/io/reports.py
      - lfo/io/schema.py
      - lfo/io/tables.py
      - lfo/learning/__init__.py
      - lfo/learning/datasets.py
      - lfo/learning/imitator.py
      - lfo/learning/serving.py
      - lfo/parallel.py
      - lfo/pipeline/__init__.py
      - lfo/pipeline/command.py
      - lfo/pipeline/commands/__init__.py
      - lfo/pipeline/commands/train.py
      - lfo/pipeline/tracking.py
      - lfo/world/__init__.py
      - lfo/world/controllers/__init__.py
      - lfo/world/controllers/base.py
      - lfo/world/controllers/blocking.py
      - lfo/world/controllers/circle.py
      - lfo/world/controllers/cyclic_pursuit.py
      - lfo/world/controllers/leader_follower.py
      - lfo/world/controllers/star.py
      - lfo/world/controllers/wedge.py
      - lfo/world/expert.py
      - lfo/world/intruders.py
      - lfo/world/kernels.py
      - lfo/world/mission.py
      - lfo/world/policies.py
      - lfo/world/robot.py
    params:
      - team
      - intruders
      - train
      - imm
    outs:
      - data/models/imm
      - reports/train/imm_detail.json:
          cache: false
    metrics:
      - reports/train/imm.json:
          cache: false
    plots:
      - reports/train/imm_curve.png:
          cache: false

  train_imm_smoothed:
    cmd: python stages/train.py --variant imm_smoothed
    deps:
      - stages/train.py
      - data/observations
      - data/labels
      - lfo/__init__.py
      - lfo/config.py
      - lfo/errors.py
      - lfo/evaluation/__init__.py
      - lfo/evaluation/metrics.py
      - lfo/evaluation/plots.py
      - lfo/inference/__init__.py
      - lfo/inference/fused.py
      - lfo/inference/imm.py
      - lfo/inference/labelling.py
      - lfo/inference/linalg.py
      - lfo/inference/safety.py
      - lfo/io/__init__.py
      - lfo/io/atomic.py
      - lfo/io/catalog.py
      - lfo/io/figures.py
      - lfo/io/files.py
      - lfo/io/policy_file.py
      - lfo/io/reports.py
      - lfo/io/schema.py
      - lfo/io/tables.py
      - lfo/learning/__init__.py
      - lfo/learning/datasets.py
      - lfo/learning/imitator.py
      - lfo/learning/serving.py
      - lfo/parallel.py
      - lfo/pipeline/__init__.py
      - lfo/pipeline/command.py
      - lfo/pipeline/commands/__init__.py
      - lfo/pipeline/commands/train.py
      - lfo/pipeline/tracking.py
      - lfo/world/__init__.py
      - lfo/world/controllers/__init__.py
      - lfo/world/controllers/base.py
      - lfo/world/controllers/blocking.py
      - lfo/world/controllers/circle.py
      - lfo/world/controllers/cyclic_pursuit.py
      - lfo/world/controllers/leader_follower.py
      - lfo/world/controllers/star.py
      - lfo/world/controllers/wedge.py
      - lfo/world/expert.py
      - lfo/world/intruders.py
      - lfo/world/kernels.py
      - lfo/world/mission.py
      - lfo/world/policies.py
      - lfo/world/robot.py
    params:
      - team
      - intruders
      - train
      - imm
    outs:
      - data/models/imm_smoothed
      - reports/train/imm_smoothed_detail.json:
          cache: false
    metrics:
      - reports/train/imm_smoothed.json:
          cache: false
    plots:
      - reports/train/imm_smoothed_curve.png:
          cache: false

  evaluate:
    cmd: python stages/evaluate.py
    deps:
      - stages/evaluate.py
      # the whole directory, though evaluate reads only truth.parquet: a dep on a file
      # inside another stage's directory output makes DVC 3.67 fail an experiment whose
      # every stage the run-cache restores, when the baseline's outputs are not in the
      # cache (e.g. a sweep point repeated across studies, in a fresh clone)
      - data/observations
      - data/models/gt
      - data/models/imm
      - data/models/imm_smoothed
      - reports/train/gt.json
      - reports/train/imm.json
      - reports/train/imm_smoothed.json
      - reports/train/gt_detail.json
      - reports/train/imm_detail.json
      - reports/train/imm_smoothed_detail.json
      - lfo/__init__.py
      - lfo/config.py
      - lfo/errors.py
      - lfo/evaluation/__init__.py
      - lfo/evaluation/closed_loop.py
      - lfo/evaluation/metrics.py
      - lfo/evaluation/plots.py
      - lfo/io/__init__.py
      - lfo/io/atomic.py
      - lfo/io/catalog.py
      - lfo/io/episodes.py
      - lfo/io/figures.py
      - lfo/io/files.py
      - lfo/io/mcapfile.py
      - lfo/io/messages.py
      - lfo/io/policy_file.py
      - lfo/io/protowire.py
      - lfo/io/reports.py
      - lfo/io/schema.py
      - lfo/io/tables.py
      - lfo/learning/__init__.py
      - lfo/learning/imitator.py
      - lfo/learning/serving.py
      - lfo/parallel.py
      - lfo/pipeline/__init__.py
      - lfo/pipeline/command.py
      - lfo/pipeline/commands/__init__.py
      - lfo/pipeline/commands/evaluate.py
      - lfo/pipeline/tracking.py
      - lfo/world/__init__.py
      - lfo/world/controllers/__init__.py
      - lfo/world/controllers/base.py
      - lfo/world/controllers/blocking.py
      - lfo/world/controllers/circle.py
      - lfo/world/controllers/cyclic_pursuit.py
      - lfo/world/controllers/leader_follower.py
      - lfo/world/controllers/star.py
      - lfo/world/controllers/wedge.py
      - lfo/world/expert.py
      - lfo/world/intruders.py
      - lfo/world/kernels.py
      - lfo/world/mission.py
      - lfo/world/policies.py
      - lfo/world/robot.py
    params:
      - seed
      - arena
      - robot
      - barrier
      - team
      - regions
      - intruders
      - controllers
      - expert
      - noise
      - mission
      - recording
      - train
      - evaluate
    outs:
      - data/evaluate
      - reports/evaluate/detail.json:
          cache: false
    metrics:
      - reports/evaluate/metrics.json:
          cache: false
    plots:
      - reports/evaluate/mission_performance.png:
          cache: false
      - reports/evaluate/imitation.png:
          cache: false
      - reports/evaluate/learning_accuracy.png:
          cache: false
      - reports/evaluate/episode.gif:
          cache: false

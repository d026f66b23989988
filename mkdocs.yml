site_name: SSRL — implicit intention estimation on a shared cart
site_description: >-
  Situation-Sensitive Reinforcement Learning: a Follower that infers a Leader's hidden goal from the
  physics of a shared cart (MuJoCo / dm_control). The science behind the README's tables.
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
nav:
  - Home: index.md
  - A first experiment: first-experiment.md
  - Does the task need intention?: compliance.md
  - "The benchmark: a Leader who lets go": benchmark.md
  - The task and its physics: task.md
  - The Follower: follower.md
  - Experiment 1: experiment1.md
  - When the Leader switches often: switching.md
  - Experiment 2: experiment2.md
  - What reproduces from the paper: reproduce.md
  - Sweeps over seeds: sweeps.md
  - Videos: videos.md
  - Gymnasium, PettingZoo, SB3: adapters.md
  - A deep-RL Follower: deeprl.md
  - Bring your own Follower: your-follower.md
  - Play, a person leads: play.md
  - Reliability: reliability.md
  - Glossary: glossary.md
validation:
  nav:
    omitted_files: warn
  links:
    not_found: warn
    anchors: warn
exclude_docs: |
  results/

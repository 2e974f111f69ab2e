site_name: oet-gym
site_description: Simulated and real optoelectronic-tweezers micromanipulation environments and planners
repo_url: https://github.com/oet-gym/oet-gym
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
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
exclude_docs: |
  gen_config.py
  img/make_rendering_images.py
nav:
  - Getting started: index.md
  - Environment:
      - The environments: environment.md
      - Configuration reference: config.md
  - Patterns: patterns.md
  - Rendering: rendering.md
  - Physics: physics.md
  - Policies:
      - Expert planners: planners.md
      - Evaluation: evaluation.md
      - Expert data set: dataset.md
      - IHVIN-GAT model: ihvin_gat.md
      - Reinforcement learning: rl.md
  - Real rig: rig.md
  - Benchmarks: benchmarks.md
  - Design: architecture.md

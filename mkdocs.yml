site_name: slider-dock
site_description: SliderDock-v0, a Gymnasium environment of the Slider floating platform, and a provably safe CBF shield for any docking policy.
docs_dir: docs
site_dir: site
strict: true
hooks:
  - tools/mkdocs_hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The environment: environment.md
  - The shield: shield.md
  - The safety derivation: safety.md
  - Evidence: evidence.md
  - Performance: performance.md
  - Reinforcement learning: rl.md
  - Third-party clients: clients.md
  - Against OmniSafe's PPOLag: omnisafe.md
  - Loading models safely: models.md
  - Long runs: long-runs.md
  - Scale-out on Ray: ray.md
  - Errata of the paper: errata.md
  - Known limitations: limitations.md
  - API reference:
      - slider_gym: api/slider_gym.md
      - shields: api/shields.md
      - agents: api/agents.md
      - experiments: api/experiments.md
  - Changelog: changelog.md

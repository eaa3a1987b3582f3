site_name: lfdo_env
site_description: Leader-follower tracking with distributed disturbance observers (Yan & Fang) as a PettingZoo/Gymnasium RL benchmark
repo_name: lfdo_env
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default

nav:
  - Home: index.md
  - Env card: env-card.md
  - Environments: envs.md
  - The model: model.md
  - Numerics: numerics.md
  - Robustness axes: robustness.md
  - Attacks and adversaries: attacks.md
  - The reward: reward.md
  - Baselines and training: baselines.md
  - Dev pilots: pilots.md
  - Shipped models: model-cards.md
  - Integrations: integrations.md
  - Performance: performance.md
  - Results: results.md
  - Notes on the paper: paper-notes.md
  - Contributing: contributing.md

exclude_docs: |
  render_results.py
  render_reward.py
  render_pilots.py
  render_classical.py
  render_env_card.py
  render_attacks.py
  _blocks.py
  data/

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

site_name: torchrl-simmetric
site_description: >-
  Controllability representations for RL with recursive state similarity metrics, on TorchRL
  (a reproduction of Black, "Learning Interaction-Based Representations for Reinforcement
  Learning Using Recursive State Similarity Metrics").
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # Some package docstrings list several parameters on one line ("a, b: ...") or leave
            # a type to the signature; griffe would warn on each, which --strict turns into errors.
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [!relative $config_dir]  # CHANGELOG.md, whatever the working directory
      check_paths: true

# `mkdocs build --strict` fails on any of these (tests/test_docs.py runs it).
validation:
  omitted_files: warn
  not_found: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Guide:
      - Environments: envs.md
      - Offline datasets: datasets.md
      - The objectives: objectives.md
      - Pretraining psi and phi: pretraining.md
      - DQN + HER and Fig. 2: dqn_her.md
      - The point mass: point_mass.md
      - Distractors: distractors.md
      - Configuration reference: configuration.md
  - Results:
      - Results: results.md
      - Fidelity to the exact metric: fidelity.md
      - Benchmarks: benchmarks.md
  - API reference:
      - torchrl_simmetric: api/index.md
      - envs: api/envs.md
      - data: api/data.md
      - modules: api/modules.md
      - objectives: api/objectives.md
      - pretrain: api/pretrain.md
      - dqn: api/dqn.md
      - analysis: api/analysis.md
      - folders: api/folders.md
      - support modules: api/support.md
  - Changelog: changelog.md

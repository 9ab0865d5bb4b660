site_name: fence-patrol
site_description: >-
  Multi-robot fence patrol against intruders: a PettingZoo environment, exact analytic ppd,
  and trained policies measured against it
docs_dir: docs
site_dir: site
# pages as page.html, not page/index.html: the built site works opened from disk (file://),
# where a link to a folder shows the folder's listing instead of its index.html
use_directory_urls: false
repo_url: ""
strict: true
hooks:
  - tools/mkdocs_hooks.py
  # docs/cli.md's reference: every command's --help, rendered from the live parsers
  - tools/mkdocs_cli_reference.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo

extra:
  polyfills:
    - assets/iframe-worker/shim.js

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  # search from disk: the index inlined as a script (material's offline plugin), and the
  # Web Worker it runs in shimmed for file:// by iframe-worker 1.0.4 (MIT, squidfunk), kept in
  # docs/assets/iframe-worker/ so that nothing is fetched from the network
  - offline
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorial: tutorial.md
  - The model: model.md
  - "Teams: territories and sensing": teams.md
  - "Large teams under the shared draw": coordinated-bounds.md
  - The analytic engine: analytic.md
  - The environment: environment.md
  - Monte Carlo validation: validation.md
  - Training:
      - Guide: training.md
      - Run folders: run-folders.md
      - The timed intruder: training-timed.md
      - Coordinated teams: training-teams.md
  - Sweeps: sweeps.md
  - MARL libraries:
      - Overview: marl-libraries.md
      - TorchRL: marl/torchrl.md
      - Tianshou: marl/tianshou.md
      - SuperSuit + SB3: marl/supersuit-sb3.md
      - BenchMARL: marl/benchmarl.md
      - RLlib: marl/rllib.md
      - AgileRL: marl/agilerl.md
  - Exact scores for any policy: scoring.md
  - The MARL benchmark: benchmark.md
  - The intruder as an agent: adversary.md
  - The game value: game.md
  - The price of partition: partition.md
  - Command line:
      - Guide and reference: cli.md
      - JSON output: cli-json.md
  - Benchmarks: benchmarks.md
  - Reliability: reliability.md
  - Results:
      - Training: results/training.md
      - Aggregated PPO's settings: results/aggregated.md
      - Sweeps: results/sweeps.md
      - The timed intruder: results/timed.md
      - "The timed intruder, expensive turns": results/timed-turns.md
      - "The timed intruder, finite patience": results/timed-patience.md
      - Teams: results/teams.md
      - "Teams against the timed intruder": results/teams-timed.md
      - The intruder as an agent: results/adversary.md
      - The game value and partition: results/game.md
      - "Benchmarks: engine and simulator": results/benchmarks.md
      - "Benchmarks: the trainers": results/trainer-speed.md
  - Glossary: glossary.md
  - Development: development.md
  - API reference:
      - analytic: api/analytic.md
      - fence_env: api/fence_env.md
      - agents: api/agents.md
      - fence_patrol: api/fence_patrol.md
      - agents.training: api/training.md

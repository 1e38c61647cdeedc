site_name: sensorless_ctrl
site_description: Speed-sensorless robot motion control on Pinocchio
docs_dir: docs
nav:
  - Home: index.md
  - Installation: installation.md
  - Quick start: quickstart.md
  - Architecture: architecture.md
  - Concepts: concepts.md
  - Writing a controller: custom_controller.md
  - Mathematics: mathematics.md
  - Choosing a velocity estimator: velocity_estimators.md
  - Modelling choices: modelling.md
  - Command line: cli.md
  - Scenario files: scenario.md
  - Tuning: tuning.md
  - Design with guarantees: design.md
  - Identification: identification.md
  - Actuators and chattering: actuators.md
  - Engines and sweeps: scaling.md
  - Symbolic export: symbolic.md
  - Deploying as C: deploy.md
  - API reference: api.md
  - Reproduction study: reproduction.md
  - Benchmark report: benchmark.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            members_order: source
markdown_extensions:
  - tables
  - admonition
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
exclude_docs: |
  make_dataflow.py
  gen_cli.py
  gen_api.py
  reference/
  gen_scenario.py
  make_reproduction.py
  study/report.md
  velocity_estimators.md.in

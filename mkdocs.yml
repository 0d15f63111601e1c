site_name: UTM ground station
site_description: A data-driven multi-UAV ground station with a software-in-the-loop fleet, MAVLink and zenoh
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - gen-files:
      scripts:
        - docs/scripts/gen_cli.py
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
exclude_docs: |
  scripts/
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The ground station: station.md
  - The live map: live-map.md
  - The vehicles: vehicles.md
  - The contract: contract.md
  - Trust: trust.md
  - Wind in flight and replanning: wind.md
  - Scale and several hosts: scale.md
  - The avoider:
      - Design: avoider/index.md
      - The UAV regime and its training: avoider/uav-regime.md
  - The paper's experiments: experiments.md
  - Scenario files: scenarios.md
  - Scripted mission tests: mission-tests.md
  - Planner commands: planner.md
  - Benchmarks: benchmarks.md
  - Troubleshooting: troubleshooting.md
  - Command-line reference: cli.md

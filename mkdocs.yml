site_name: daq
site_description: Data acquisition and benchmarking for SMA-driven soft robot limbs
strict: true
docs_dir: docs
site_dir: site
exclude_docs: |
  hooks/
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.suggest
  palette:
    - scheme: default
      toggle: { icon: material/brightness-7, name: Dark mode }
    - scheme: slate
      toggle: { icon: material/brightness-4, name: Light mode }
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
# Every figure a page shows comes from the code or a result file (docs/hooks/figures.py).
hooks:
  - docs/hooks/figures.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - User guide:
      - Running trials: guide/running-trials.md
      - Watching a trial: guide/watching.md
      - Controller plug-ins: plugins.md
      - Schedules: guide/schedules.md
      - Comparing controllers: guide/comparing.md
      - Disturbance rejection: disturbance.md
      - Sweeps: guide/sweeps.md
      - The simulated limb: guide/simulated-limb.md
      - Engines, loop and kernel: engines.md
      - Real limbs, serial and BLE: guide/real-limbs.md
      - Firmware: guide/firmware.md
      - Replay, import and golden recordings: guide/replay-import.md
      - Reports and plots: guide/reports-plots.md
      - Reading campaigns and sweeps: reports.md
      - Robust stability: guide/stability.md
      - Timing, safety and recordings: guide/timing-safety.md
      - Development: guide/development.md
  - Reference:
      - Command line: reference/cli.md
      - Python API:
          - daq: reference/api/daq.md
          - daq.core: reference/api/daq.core.md
          - daq.link: reference/api/daq.link.md
          - daq.recording: reference/api/daq.recording.md
          - daq.sim: reference/api/daq.sim.md
          - daq.analysis: reference/api/daq.analysis.md
          - daq.emulator: reference/api/daq.emulator.md
          - daq.drivers: reference/api/daq.drivers.md
          - daq.trial: reference/api/daq.trial.md
          - daq.model: reference/api/daq.model.md
          - daq.campaign: reference/api/daq.campaign.md
          - controllers: reference/api/controllers.md
      - Architecture: architecture.md
      - The campaign engine: campaigns.md
      - Link protocol: protocol.md
      - Stability analysis: stability.md
      - Firmware: firmware/README.md
      - Golden recordings: data/README.md
      - Benchmarks: benchmarks/README.md
  - Decisions:
      - decisions/index.md
      - decisions/0001-timing-loop.md
      - decisions/0002-simulated-limb-structure.md
      - decisions/0003-live-panel-in-idle-time.md
      - decisions/0004-recording-format.md
      - decisions/0005-campaigns-and-sweeps.md
      - decisions/0006-docs-from-the-code.md

site_name: dualarm
site_description: Self-collision monitoring for dual-arm upper-limb rehabilitation robots
docs_dir: docs
strict: true
hooks:
  - mkdocs_hooks.py
nav:
  - Home: index.md
  - Concepts:
      - The model: concepts/model.md
      - Geometry and its proof: concepts/geometry.md
  - Guides:
      - A lab set-up with two LBRs: guides/lab-setup.md
      - Simulation: guides/simulation.md
      - ROS 2: guides/ros2.md
      - Fleet analysis: guides/fleet.md
      - Live view: guides/view.md
      - Sunrise (Java) client: guides/sunrise-java.md
  - Reference:
      - Command line: reference/cli.md
      - Config keys: reference/config.md
      - Log format: reference/logs.md
      - Monitor protocol: reference/protocol.md
      - Python API: reference/api.md
  - Results: results.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2

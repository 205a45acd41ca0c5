# The API reference, built from the docstrings: `mkdocs build --strict` (the test suite builds it)
site_name: m3p API reference
docs_dir: docs/api
site_dir: build/api
strict: true
nav:
  - Overview: index.md
  - On a robot: robot.md
  - Worlds and models: worlds.md
  - Belief: belief.md
  - Planning: planning.md
  - Simulation and evaluation: simulation.md
  - Gymnasium and ROS 2: integration.md
  - Parameters and errors: parameters.md
plugins:
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: null
            show_source: false
            members_order: source
            filters: ["!^_"]
            show_root_heading: true
            heading_level: 2

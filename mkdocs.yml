# The documentation site: docs/ as pages, the API reference from the docstrings (mkdocstrings, read statically).
# Built by .ci/run with --strict: a broken link, a missing page or a docstring the reader cannot parse fails CI.
site_name: SPOC fleet
site_description: Evolve, simulate, fly and export quadcopter swarms (Sensor Placement Optimisation using Co-evolution)
docs_dir: docs
site_dir: site
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - Architecture: architecture.md
  - Files: files.md
  - Mission fields: mission.md
  - Evolution: evolution.md
  - Flying: fly.md
  - Deploying on a FINken: deploy.md
  - Export: export.md
  - Simulation:
      - JSBSim FINken: simulation-jsbsim.md
      - MAVLink vehicle: simulation-mavlink.md
      - Reality gap: reality-gap.md
      - Fidelity: fidelity.md
  - Results: results.md
  - Benchmarks: benchmarks.md
  - API reference:
      - Domain core: api/core.md
      - Simulators: api/simulators.md
      - Evolution: api/evolution.md
      - Flight stack: api/fly.md
      - Export: api/export.md

site_name: quadfl
site_description: Physics-backed validation of quadrotor trajectory-tracking controllers
docs_dir: docs
site_dir: site            # git-ignored; `mkdocs build --strict` writes the HTML here
use_directory_urls: false # the built site opens straight from disk
strict: true
exclude_docs: |         # the build's own hooks (below) are not pages or assets of the site
  /hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true      # LaTeX kept as \( .. \) / \[ .. \]; docs/hooks/mathml.py renders it to MathML
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_css:
  - assets/mathml.css     # the display of the MathML below

hooks:
  # Equations to MathML at build time (latex2mathml): the site shows them with no script and no network;
  # a formula that does not convert fails the build.
  - docs/hooks/mathml.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            docstring_options:
              warnings: false            # a docstring that does not parse as numpydoc renders as text
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            heading_level: 2

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guide:
      - The model and conventions: model.md
      - Equations and where they live: equations.md
      - Scenarios: scenarios.md
      - Vehicles: vehicles.md
      - Controllers and the interface: controllers.md
      - Checking feasibility (quadfl check): check.md
      - Comparing controllers (quadfl compare): compare.md
      - Many runs, sweeps and Dask: sweeps.md
      - Requirements and falsification (quadfl verify): verify.md
      - "Rotor speeds, aerodynamics, latency, estimators": effects.md
      - "Real flights: import, identify, replay": flights.md
      - "Learning: Gymnasium environments and the policy contract": gym.md
      - "Learned policies as controllers": policies.md
      - Videos, figures and the report: videos.md
      - The engine and speed: engine.md
      - The log schema: logs.md
      - Validation evidence: validation.md
      - Project layout: layout.md
  - API reference:
      - Overview: api/index.md
      - The public API: api/public.md
      - quadfl.model: api/model.md
      - quadfl.trajectory: api/trajectory.md
      - quadfl.control: api/control.md
      - quadfl.scenario and quadfl.log: api/scenario.md
      - quadfl.sim: api/sim.md
      - Simulator and BatchSimulator: api/simulator.md
      - quadfl.viz: api/viz.md
      - quadfl.studies: api/studies.md
      - quadfl.verify: api/verify.md
      - quadfl.flight: api/flight.md
      - quadfl.gym: api/gym.md
      - quadfl.errors and helpers: api/errors.md
  - Changelog: changelog.md

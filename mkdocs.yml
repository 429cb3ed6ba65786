# The documentation site: `pip install ".[docs]"`, then `mkdocs build --strict` writes site/
# (a static folder that opens offline: the offline plugin, no web fonts). --strict turns every
# warning, a broken internal link or an API page whose module cannot be read, into a failure.
site_name: soacosim
site_description: Python-first, Simulink-like co-simulation of industrial serial robots
docs_dir: docs
site_dir: site
use_directory_urls: false
strict: true
# the build's own code, not a page or a file of the site
exclude_docs: |
  hooks/

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy

plugins:
  - search
  - offline
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            show_signature_annotations: false

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

nav:
  - Home: index.md
  - Install and quick start: install.md
  - Tutorials:
      - Your robot: tutorials/your-robot.md
      - Your controller: tutorials/your-controller.md
      - Your loop's margins: tutorials/your-margins.md
      - Your study: tutorials/your-study.md
      - The thesis, chapter 6: tutorials/thesis.md
  - Gallery: gallery/index.md
  - Guides:
      - Using the API: api-guide.md
      - Real robots (URDF): robots.md
      - Scenarios: scenarios.md
      - Run folders and animations: runs.md
      - Results and output files: results.md
      - The native engine: engine.md
      - Native kernels: native-kernels.md
      - The FMU: fmu.md
      - Sweeps (Dask): studies.md
      - Sweep files: sweeps.md
  - The thesis study: thesis.md
  - Performance: performance.md
  - References: references.md
  - API reference:
      - api/index.md
      - plant: api/plant.md
      - fmu: api/fmu.md
      - controllers: api/controllers.md
      - cosim: api/cosim.md
      - cosim.results: api/cosim.results.md
      - cosim.core: api/cosim.core.md
      - cosim.scenario: api/cosim.scenario.md
      - cosim.report: api/cosim.report.md
      - cosim.analysis: api/cosim.analysis.md
      - cosim.studies: api/cosim.studies.md

# the gallery's runs, figures and animations, made when the site is built (docs/hooks/gallery.py)
hooks:
  - docs/hooks/gallery.py

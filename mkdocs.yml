site_name: jaxdem
site_description: Differentiable discrete element method for geomechanics, in JAX
docs_dir: docs
theme:
  name: readthedocs
strict: true
nav:
  - Getting started: index.md
  - User guide:
      - Scene configs: configs.md
      - Running, results files and restart: running.md
      - Examples: examples.md
      - "Virtual laboratory: periodic cells, servo, triaxial": lab.md
      - "Specimens: measured": specimens.md
      - "Analysis gallery (stress, strain, fabric, plots)": gallery.md
      - "Rigid clumps and particle orientations": clumps.md
      - "Calibration and parameter sweeps": calibration.md
  - Physics and design:
      - Design and modelling decisions: design.md
      - Extending (new contact laws): extending.md
      - "Contact physics: rolling, Mindlin-Deresiewicz, Thornton, bonds": contact_physics.md
  - Accuracy: accuracy.md
  - Performance:
      - Settle benchmark against LIGGGHTS: performance.md
      - Analysis of large trajectories: performance_analysis.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false   # types are in the signatures where they help; shapes are in the prose
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
not_in_nav: |
  performance_notes.md

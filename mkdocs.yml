site_name: jaxvisco
site_description: Differentiable elastic and viscoelastic materials and free-surface flows in JAX
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Materials: materials.md
  - Rheometry and fitting: rheometry.md
  - The capillary thread: thread.md
  - Reliability: reliability.md
  - Extending: extending.md
  - Performance and accuracy: performance.md
  - Notebooks:
      - "Fig. 2: the thinning polymer thread": notebooks/fig2_thinning.ipynb
      - "Fig. 3: the collapse to the plateau": notebooks/fig3_collapse.ipynb
      - "Figs. 4-5: the elastic equilibrium": notebooks/fig4_5_equilibrium.ipynb
      - "Figs. 6-7: the Johnson-Segalman thread": notebooks/fig6_7_johnson_segalman.ipynb
      - "Fig. 8: methods I and II": notebooks/fig8_methods.ipynb
      - Rheometry: notebooks/rheometry.ipynb
      - The thread: notebooks/thread.ipynb
  - API: api.md
plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include: ["*.ipynb"]
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            heading_level: 3
exclude_docs: |
  make_performance.py
  notebooks/execute.py
markdown_extensions:
  - tables
  - admonition
  - pymdownx.superfences

# `make docs`: the reference (mkdocstrings, from the docstrings) and the workflow pages, built in strict mode
# (a broken reference or link fails the build). The workflow pages are written by docs/gen_workflows.py,
# which runs each command and keeps its real output.
site_name: flatport
site_description: Exact flat-port refraction for underwater cameras
docs_dir: docs
site_dir: build/site
strict: true
# docs/ also holds the benchmark report's data; the workflow generator is not a page
exclude_docs: |
  gen_workflows.py
theme:
  name: readthedocs
nav:
  - Home: index.md
  - Workflows:
      - Mono housing: workflows/mono.md
      - Stereo rig: workflows/stereo.md
      - Triangulation and lengths: workflows/triangulation.md
      - Dense depth: workflows/dense.md
      - Rig with port groups: workflows/rig.md
      - Conversion between tools: workflows/conversion.md
      - Advice and measuring: workflows/advise_measure.md
  - API reference:
      - flatport (the core): reference/flatport.md
      - flatport.calib: reference/calib.md
      - flatport.reconstruct: reference/reconstruct.md
      - flatport.data_synth: reference/data_synth.md
      - flatport.cli: reference/cli.md
  - Benchmarks: benchmarks.md
  - Triangulation benchmark: triangulate_bench.md
hooks:
  - .ci/mkdocs_hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [build/api]  # the installed layout, laid out by .ci/mkdocs_hooks.py
          options:
            docstring_style: google
            # the docstrings are prose with shapes, not typed Google sections: do not ask for a type per argument
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_submodules: false
markdown_extensions:
  - toc:
      permalink: true

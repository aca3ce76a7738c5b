site_name: raytrace_jax
site_description: A differentiable, jit-compiled Whitted ray tracer in pure JAX
repo_name: raytrace_jax
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - pymdownx.arithmatex:
      generic: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            members_order: source
            show_signature_annotations: false
            separate_signature: true
            show_bases: false
            filters: ["!^_"]
            heading_level: 3

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Getting started: index.md
  - Tutorial: tutorial.md
  - How-to guides:
      - Scene files and the course presets: howto/scene-files.md
      - Meshes: howto/meshes.md
      - Fit to a photograph: howto/fit-photograph.md
      - Batches and devices: howto/batches.md
      - Check gradients: howto/check-gradients.md
      - Add a primitive kind: howto/new-shape.md
      - Beyond the lecture (extensions): extensions.md
  - Explanations:
      - How it is built: architecture.md
      - Gradients of a ray tracer: gradients.md
      - Edge-aware gradients: edges.md
      - Fitting, solvers and their cost: fitting.md
      - The course's reference images: reference-images.md
  - API reference:
      - Rendering: api/rendering.md
      - Scenes, cameras, materials: api/scene.md
      - Geometry: api/geometry.md
      - Lights: api/lights.md
      - Gradients and fitting: api/fitting.md
      - Files and images: api/io.md
  - Benchmarks: speed.md
  - Changelog: changelog.md

# Jupyter Book 1.x (Sphinx): builds offline. Source folder: book/ (see the Makefile).
title: "rolnn: reduced-order control with learned Lagrangian latent dynamics"
author: rolnn developers
copyright: "2026"
only_build_toc_files: true
exclude_patterns: [_build, "**.ipynb_checkpoints"]

bibtex_bibfiles:
  - references.bib

execute:
  # The book renders the notebooks as executed by papermill (make notebooks); it never runs them.
  execute_notebooks: "off"

parse:
  myst_enable_extensions: [amsmath, colon_fence, deflist, dollarmath]

# No launch or live-code buttons: the book is read offline, and thebe would load its kernel client from a CDN
launch_buttons:
  thebe: false
  binderhub_url: ""
  jupyterhub_url: ""
  colab_url: ""

html:
  use_repository_button: false
  use_issues_button: false
  home_page_in_navbar: true

sphinx:
  local_extensions:
    rolnn_docstrings: book/_ext
  # MathJax 3 ships with the build (sphinx-mathjax-offline, a pip package): no page requests anything from outside
  # autodoc + viewcode: book/api.md documents the paper map's code, each object linked to its highlighted source
  extra_extensions: ["sphinx-mathjax-offline", "sphinx.ext.autodoc", "sphinx.ext.viewcode"]
  config:
    # signatures without annotations (numpy / torch types are not documented here); docstrings' Python roles
    # resolve where their target is on the API page and stay plain text elsewhere
    autodoc_typehints: none
    autodoc_member_order: bysource
    autodoc_preserve_defaults: true
    nitpick_ignore_regex: [["py:.*", ".*"]]
    mathjax_path: mathjax/tex-chtml.js
    html_show_copyright: false
    # progress bars (tqdm) go to stderr: keep them out of the rendered pages
    nb_output_stderr: remove
    # tables displayed by the notebooks (IPython Markdown outputs) need MyST, not plain CommonMark
    nb_render_markdown_format: myst
    suppress_warnings: ["mystnb.unknown_mime_type"]
    mathjax3_config:
      tex:
        macros:
          bm: ["\\boldsymbol{#1}", 1]
          dbmq: "\\dot{\\boldsymbol q}"
          ddbmq: "\\ddot{\\boldsymbol q}"
          checkbmq: "\\check{\\boldsymbol q}"
          dcheckbmq: "\\dot{\\check{\\boldsymbol q}}"
          ddcheckbmq: "\\ddot{\\check{\\boldsymbol q}}"
          bmqdes: "\\boldsymbol q_{\\text{d}}"
          bmtau: "\\boldsymbol\\tau"
          mathcalq: "\\mathcal Q"
          checkmathcalq: "\\check{\\mathcal Q}"
          tangentbundleq: "T\\mathcal Q"
          rhoq: "\\rho_{\\mathcal Q}"
          varphiq: "\\varphi_{\\mathcal Q}"
          massmatrix: "\\boldsymbol M(\\boldsymbol q)"
          checkbmM: "\\check{\\boldsymbol M}"
          checkbmC: "\\check{\\boldsymbol C}"
          checkbmD: "\\check{\\boldsymbol D}"
          checkbmg: "\\check{\\boldsymbol g}"
          Kp: "\\boldsymbol K_{\\text p}"
          Kd: "\\boldsymbol K_{\\text d}"
          checkKp: "\\check{\\boldsymbol K}_{\\text p}"
          checkKd: "\\check{\\boldsymbol K}_{\\text d}"
          SPDn: "\\mathcal S_{++}^{n}"
          SPDd: "\\mathcal S_{++}^{d}"

"""CLI command modules: each parses its options, calls the library, and reports. No numerics here.

Rules every command follows (a new command too — ``tests/cli/test_output_policy.py`` runs all of them):

* **Outputs** go through :mod:`headingkit.outputs`, the one output policy. First thing in the command body, before
  any heavy import or work, check every output path: ``check_output_file(path, force=force, option="--out")`` for
  a file (an existing one is refused unless ``--force``: :class:`~headingkit.errors.OutputExistsError`, exit
  code 6 everywhere), ``check_output_dir(path)`` for an output directory (created or reused; the command replaces
  only its own files there). Then write each file through ``outputs.replacing(path)`` (temporary file in the
  same directory + rename, target permissions kept) — never straight to the target. Every command that writes
  files has a ``--force`` option.
* **Fail fast**: module level imports only light things (typer, rich, :mod:`headingkit.errors`,
  :mod:`headingkit.outputs`, name lists); the stages are imported inside the command after the argument and path
  checks, so ``--help`` and a bad path answer in a fraction of a second. Input paths use typer's ``exists=True``.
* **Printing** (:mod:`headingkit.commands._console`): results on stdout, messages, progress and one-line facts
  (``wrote …``, ``recorded …``) on stderr; tables and live displays only on a terminal (``print_rows`` falls back
  to plain lines), and nothing is wrapped when piped.
* **Errors**: raise a :class:`~headingkit.errors.HeadingkitError` naming the problem; :func:`headingkit.cli.main`
  prints it without a traceback and exits with its code (``headingkit.errors.EXIT_CODES``).
"""

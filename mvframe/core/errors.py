"""The exceptions mvframe raises, and which of them are the user's to fix (exit status 2)."""

from __future__ import annotations


class MvframeError(Exception):
    """Base of every error mvframe raises on purpose."""

    exit_code = 1


class InputError(MvframeError):
    """Bad input or usage: a file, view, option or value the user can fix.

    The message names the thing at fault. The command line prints it on one line and exits
    with status 2, without a traceback.
    """

    exit_code = 2


class SceneFormatError(InputError):
    """A scene folder or ``scene.json`` that does not validate."""


class ImageReadError(InputError):
    """An image that is missing, truncated or cannot be decoded."""


class RequirementError(InputError):
    """An editor or renderer needs something the scene lacks (a proxy, a mask layer...)."""


class UnknownComponentError(InputError):
    """A name that no installed plugin provides; the message lists the available ones."""


class PluginError(MvframeError):
    """A plugin that failed to import or register (reported, then skipped)."""

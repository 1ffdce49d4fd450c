"""``hazviz annotate SOURCE``: ground truth for a user's own recording, labelled in the rectified views.

The viser panel is thin: :mod:`.canvas` draws a view with its boxes into the scene's background
image and maps the browser's pointer back to view pixels, :mod:`.panel` turns buttons, keys and
pointer gestures into :class:`~hazviz.labelling.session.Session` actions, and :mod:`.launch` is
the command. Every rule of what an action does lives in :mod:`hazviz.labelling`.
"""

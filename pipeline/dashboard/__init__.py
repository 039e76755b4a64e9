"""The live dashboard (`firerig serve`, `firerig record --serve`): library code, no argparse.

server    the aiohttp web server and its page (page.html), fed by capture.live.LiveState snapshots
session   takes started from the page: record() in a thread of its own, into a take folder
"""

from .server import Dashboard, StateBuilder, is_loopback
from .session import TakeStarter, check_folder

__all__ = ["Dashboard", "StateBuilder", "TakeStarter", "check_folder", "is_loopback"]

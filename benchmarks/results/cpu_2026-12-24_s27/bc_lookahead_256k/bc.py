"""Scratch: vwarp.train with the warm start's regression given U updates (env VW_UPDATES)."""
import os, sys
import vwarp.learn.warmstart as ws
orig = ws.clone_teacher
U = int(os.environ.get("VW_UPDATES", "400"))
def patched(*a, **k):
    k["updates"] = U
    return orig(*a, **k)
ws.clone_teacher = patched
from vwarp.train import main
sys.exit(main(sys.argv[1:]))

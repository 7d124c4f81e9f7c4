"""The X display, below the renderers: :func:`display_problem` (can a window open here? probed in
a child process, since Taichi ends the process when GLFW cannot start), :func:`opening_window`
(GLFW failing anyway, now and then: the command is started again, then told what to do) and
:class:`X11Keys` (the key presses GGUI drops, read from the window's own X11 events). Only ctypes
and libX11; imports ``scenes.input`` for key names.
"""
import ctypes
import ctypes.util
import os
import subprocess
import sys
import time
from contextlib import contextmanager

from .input import key_name

PROBE_TIMEOUT_S = 10.0  # a display that has not answered by then counts as unreachable

# Opens the X display named by DISPLAY with libX11 (what GLFW does first) and says whether it answered.
_PROBE = ("import ctypes, ctypes.util, sys\n"
          "name = ctypes.util.find_library('X11') or 'libX11.so.6'\n"
          "try:\n    x11 = ctypes.cdll.LoadLibrary(name)\n"
          "except OSError:\n    sys.exit(4)\n"
          "x11.XOpenDisplay.restype = ctypes.c_void_p\n"
          "sys.exit(0 if x11.XOpenDisplay(None) else 3)\n")


def display_problem() -> str | None:
    """Why no window can open here, or None when the X display answers.

    Probed in a short child process (no Taichi, so it starts quickly) before any window is made, because
    Taichi ends the whole process (status 0 or 1, "cannot initialize GLFW") when GLFW cannot reach
    the display: no ``except`` can catch that. The child also bounds a display that hangs.
    """
    display = os.environ.get("DISPLAY")
    if not display:
        return "no display: DISPLAY is not set"
    try:
        status = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True,
                                timeout=PROBE_TIMEOUT_S).returncode
    except subprocess.TimeoutExpired:
        return f"the display DISPLAY={display} did not answer within {PROBE_TIMEOUT_S:g} s"
    if status == 0:
        return None
    if status == 4:
        return "libX11 is not installed (apt-get install libx11-6)"
    return f"the display DISPLAY={display} cannot be reached"


# -- GLFW that fails to start ---------------------------------------------------------------------
WINDOW_TRIES = 3  # launches of the command in all before giving up
WINDOW_RETRY_S = 0.5  # the wait before the next one
TRY_ENV = "TQ_WINDOW_TRY"  # which launch this is (1, 2, ...), for the next one
_opening = {"on": False}


def _window_failed(_arg) -> None:
    """A C exit handler: Taichi calls ``exit()`` when GLFW cannot start (it prints "cannot
    initialize GLFW"), which no ``except`` can catch. While a window is being opened, this starts
    the same command again (exec, same arguments and folder) after a short wait, up to
    ``WINDOW_TRIES`` launches, and then says what to do."""
    if not _opening["on"]:
        return
    tried = int(os.environ.get(TRY_ENV, "1") or 1)
    display = os.environ.get("DISPLAY", "")
    if tried < WINDOW_TRIES:
        print(f"window: GLFW could not start on DISPLAY={display} (launch {tried} of {WINDOW_TRIES}); "
              f"trying again in {WINDOW_RETRY_S:g} s", file=sys.stderr, flush=True)
        time.sleep(WINDOW_RETRY_S)
        env = dict(os.environ, **{TRY_ENV: str(tried + 1)})
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
    print(f"window: GLFW could not start on DISPLAY={display} after {WINDOW_TRIES} launches. Check the display "
          "(xdpyinfo; DISPLAY, XAUTHORITY), then run the command again; --renderer fallback opens a ti.GUI "
          "window without GLFW, --offscreen renders PNG frames without a window", file=sys.stderr, flush=True)


_AT_EXIT = ctypes.CFUNCTYPE(None, ctypes.c_void_p)(_window_failed)  # kept alive while registered
_TOKEN = ctypes.c_char(0)  # the "library" the handler is registered for, so it can be taken back


@contextmanager
def opening_window(retry: bool = True):
    """Open the window inside this: if GLFW ends the process (see :func:`_window_failed`), the
    command starts again, ``WINDOW_TRIES`` launches at most. ``retry=False``: nothing changes.

    The handler is registered with glibc's ``__cxa_atexit`` for a token of its own and taken back
    with ``__cxa_finalize(token)`` once the window is open: a handler left for the normal exit would
    call into Python after the interpreter has gone."""
    libc = ctypes.CDLL(None)
    registered = retry and hasattr(libc, "__cxa_atexit") and hasattr(libc, "__cxa_finalize")
    if registered:
        libc.__cxa_atexit(_AT_EXIT, None, ctypes.byref(_TOKEN))
    _opening["on"] = registered
    try:
        yield
    finally:
        _opening["on"] = False
        if registered:
            libc.__cxa_finalize(ctypes.byref(_TOKEN))  # runs it once (now a no-op) and forgets it


# -- keys GGUI drops -----------------------------------------------------------------------------
#: Keys Taichi's GGUI never reports (its key table has letters, space, arrows, escape and a few
#: modifiers only); :class:`X11Keys` reads them from the window's X11 events instead.
GGUI_DROPPED_KEYS = frozenset("0123456789+-=,.[]")


class _XKeyEvent(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("serial", ctypes.c_ulong), ("send_event", ctypes.c_int),
                ("display", ctypes.c_void_p), ("window", ctypes.c_ulong), ("root", ctypes.c_ulong),
                ("subwindow", ctypes.c_ulong), ("time", ctypes.c_ulong), ("x", ctypes.c_int), ("y", ctypes.c_int),
                ("x_root", ctypes.c_int), ("y_root", ctypes.c_int), ("state", ctypes.c_uint),
                ("keycode", ctypes.c_uint), ("same_screen", ctypes.c_int)]


class _XEvent(ctypes.Union):
    _fields_ = [("type", ctypes.c_int), ("key", _XKeyEvent), ("pad", ctypes.c_long * 24)]


_X_KEY_PRESS, _X_KEY_PRESS_MASK = 2, 1
_X_ERRORS_IGNORED = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p)(lambda _d, _e: 0)


class X11Keys:
    """The key presses GGUI drops (digits, ``+ - = , . [ ]``, the keypad), read from the X11 events
    of this process's window through a second connection to the display.

    X11 lets several clients select key events on one window, so this connection selects KeyPress
    on the window that carries this process's ``_NET_WM_PID`` (GLFW sets it) and hands on only the
    keys in :data:`GGUI_DROPPED_KEYS`; the others still come from GGUI. Without X11 (or before the
    window exists) it reports nothing. X errors on this connection are ignored, not fatal.
    """

    def __init__(self):
        self._x11 = self._display = None
        self._window = None
        self._tries = 0
        try:
            x11 = ctypes.cdll.LoadLibrary(ctypes.util.find_library("X11") or "libX11.so.6")
        except OSError:
            return
        x11.XOpenDisplay.restype = ctypes.c_void_p
        x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
        x11.XDefaultRootWindow.restype = ctypes.c_ulong
        x11.XDefaultRootWindow.argtypes = [ctypes.c_void_p]
        x11.XInternAtom.restype = ctypes.c_ulong
        x11.XInternAtom.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int]
        x11.XQueryTree.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.POINTER(ctypes.c_ulong),
                                   ctypes.POINTER(ctypes.c_ulong), ctypes.POINTER(ctypes.POINTER(ctypes.c_ulong)),
                                   ctypes.POINTER(ctypes.c_uint)]
        x11.XGetWindowProperty.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_long,
                                           ctypes.c_long, ctypes.c_int, ctypes.c_ulong,
                                           ctypes.POINTER(ctypes.c_ulong), ctypes.POINTER(ctypes.c_int),
                                           ctypes.POINTER(ctypes.c_ulong), ctypes.POINTER(ctypes.c_ulong),
                                           ctypes.POINTER(ctypes.c_void_p)]
        x11.XSelectInput.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_long]
        x11.XPending.argtypes = [ctypes.c_void_p]
        x11.XNextEvent.argtypes = [ctypes.c_void_p, ctypes.POINTER(_XEvent)]
        x11.XLookupString.argtypes = [ctypes.POINTER(_XKeyEvent), ctypes.c_char_p, ctypes.c_int,
                                      ctypes.POINTER(ctypes.c_ulong), ctypes.c_void_p]
        x11.XKeysymToString.restype = ctypes.c_char_p
        x11.XKeysymToString.argtypes = [ctypes.c_ulong]
        x11.XFree.argtypes = [ctypes.c_void_p]
        x11.XFlush.argtypes = [ctypes.c_void_p]
        x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
        x11.XSetErrorHandler(_X_ERRORS_IGNORED)
        display = x11.XOpenDisplay(None)
        if display:
            self._x11, self._display = x11, display
            self._pid_atom = x11.XInternAtom(display, b"_NET_WM_PID", 1)

    def _pid_of(self, window: int) -> int | None:
        x11, kind, fmt = self._x11, ctypes.c_ulong(), ctypes.c_int()
        items, after, data = ctypes.c_ulong(), ctypes.c_ulong(), ctypes.c_void_p()
        if x11.XGetWindowProperty(self._display, window, self._pid_atom, 0, 1, 0, 0, ctypes.byref(kind),
                                  ctypes.byref(fmt), ctypes.byref(items), ctypes.byref(after),
                                  ctypes.byref(data)) != 0 or not data.value:
            return None
        pid = ctypes.cast(data, ctypes.POINTER(ctypes.c_long))[0] if items.value and fmt.value == 32 else None
        x11.XFree(data)
        return pid

    def _find(self, window: int, depth: int = 0) -> int | None:
        """This process's window: a depth-first walk from the root (a window manager reparents)."""
        if depth and self._pid_of(window) == os.getpid():
            return window
        if depth > 3:
            return None
        root, parent = ctypes.c_ulong(), ctypes.c_ulong()
        children, count = ctypes.POINTER(ctypes.c_ulong)(), ctypes.c_uint()
        if not self._x11.XQueryTree(self._display, window, ctypes.byref(root), ctypes.byref(parent),
                                    ctypes.byref(children), ctypes.byref(count)):
            return None
        found = None
        try:
            for i in range(count.value):
                found = self._find(children[i], depth + 1)
                if found:
                    break
        finally:
            if children:
                self._x11.XFree(children)
        return found

    def poll(self) -> tuple:
        """The dropped keys pressed since the last poll, in order (names as :func:`key_name` gives)."""
        if self._display is None:
            return ()
        x11 = self._x11
        if self._window is None:
            self._tries += 1
            if self._tries > 300 or self._tries % 10 != 1:  # walk the tree every 10th frame, 30 times at most
                return ()
            self._window = self._find(x11.XDefaultRootWindow(self._display))
            if self._window is None:
                return ()
            x11.XSelectInput(self._display, self._window, _X_KEY_PRESS_MASK)
            x11.XFlush(self._display)
        keys, event, keysym, text = [], _XEvent(), ctypes.c_ulong(), ctypes.create_string_buffer(8)
        while x11.XPending(self._display):
            x11.XNextEvent(self._display, ctypes.byref(event))
            if event.type != _X_KEY_PRESS:
                continue
            x11.XLookupString(ctypes.byref(event.key), text, 8, ctypes.byref(keysym), None)
            name = x11.XKeysymToString(keysym.value)
            key = key_name(name.decode()) if name else ""
            if key in GGUI_DROPPED_KEYS:
                keys.append(key)
        return tuple(keys)

    def close(self) -> None:
        if self._display is not None:
            self._x11.XCloseDisplay(self._display)
            self._display = None

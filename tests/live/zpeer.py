"""The Zenoh configuration the test clients share: a peer that connects to one endpoint
only (no listening, no multicast scouting), optionally authenticated by user/password."""
import json

import zenoh


def peer(endpoint, user=None, password=None):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    if user:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return conf

"""Which server a node uses (no ROS): an explicit ``~mongodb_uri`` beats mongodb_store's
``mongodb_connection_string``, which beats its ``mongodb_host``/``mongodb_port``, which beat
the default; bad values of mongodb_store's parameters are refused by name."""
import pytest

from yolo_store.storage.mongo_uri import (DEFAULT_URI, MongoParams, ServerParamError, mongodb_store_uri,
                                          params_client_uri, ros_client_uri, server_uri, with_password)

pytestmark = pytest.mark.unit

HOST_PORT = {'mongodb_host': 'hsrb.local', 'mongodb_port': 27017}
HOST_PORT_URI = 'mongodb://hsrb.local:27017/?directConnection=true'


def client(uri, store_values, **mongo):
    errors, warnings = [], []
    got = params_client_uri(MongoParams(mongodb_uri=uri, **mongo), errors.append, warnings.append, store_values)
    assert errors == [], errors
    return got


def test_precedence_explicit_uri_then_mongodb_store_then_default():
    explicit = 'mongodb://10.0.0.7:5000/'
    assert client(explicit, HOST_PORT) == explicit
    assert client('', HOST_PORT) == HOST_PORT_URI
    assert client('', dict(HOST_PORT, mongodb_connection_string='mongodb://db.local:1234/')) == \
        'mongodb://db.local:1234/'
    assert client('', {}) == DEFAULT_URI
    assert client('', None) == DEFAULT_URI
    # Empty values count as not set (a launch file's empty argument).
    assert client('', {'mongodb_host': '', 'mongodb_port': '', 'mongodb_connection_string': ''}) == DEFAULT_URI
    assert server_uri('', HOST_PORT) == (HOST_PORT_URI, "mongodb_store's mongodb_host and mongodb_port")
    assert server_uri(explicit, HOST_PORT)[1] == '~mongodb_uri'
    assert server_uri('', {})[1] == 'the default'


def test_one_of_host_and_port_takes_mongodb_stores_default_for_the_other():
    assert mongodb_store_uri({'mongodb_port': 5555}) == 'mongodb://localhost:5555/?directConnection=true'
    assert mongodb_store_uri({'mongodb_host': 'robot'}) == 'mongodb://robot:62345/?directConnection=true'
    assert mongodb_store_uri({'mongodb_port': '5555'}) == 'mongodb://localhost:5555/?directConnection=true'
    assert mongodb_store_uri({'mongodb_host': '::1', 'mongodb_port': 1}) == 'mongodb://[::1]:1/?directConnection=true'
    assert mongodb_store_uri({}) is None


def test_the_password_goes_into_the_uri_from_mongodb_store_parameters_too(monkeypatch):
    monkeypatch.setenv('T_SERVER_PW', 'secret')
    uri = client('', {'mongodb_connection_string': 'mongodb://yolo@db.local:1234/?authSource=admin'},
                 mongodb_password_env='T_SERVER_PW')
    assert uri == with_password('mongodb://yolo@db.local:1234/?authSource=admin', 'secret')


@pytest.mark.parametrize('values, named', [
    ({'mongodb_port': 'sixty'}, "mongodb_port 'sixty' is not a port number"),
    ({'mongodb_port': True}, 'mongodb_port True is not a port number'),
    ({'mongodb_port': 70000}, 'mongodb_port 70000 is not in 1..65535'),
    ({'mongodb_port': 0}, 'mongodb_port 0 is not in 1..65535'),
    ({'mongodb_host': 'user@host'}, "mongodb_host 'user@host' is not a host name or address"),
    ({'mongodb_host': 42}, 'mongodb_host 42 is not a host name or address'),
    ({'mongodb_connection_string': 'db.local:1234'}, 'mongodb_connection_string'),
])
def test_bad_mongodb_store_values_are_refused_by_name(values, named):
    with pytest.raises(ServerParamError, match='^' + named.replace('.', r'\.')):
        params_client_uri(MongoParams(), lambda *_: None, lambda *_: None, values)
    # ... but not when ~mongodb_uri names the server: they are not used then.
    assert client('mongodb://10.0.0.7:5000/', values) == 'mongodb://10.0.0.7:5000/'


def test_ros_client_uri_reads_mongodb_stores_parameters_by_relative_name():
    asked = []
    params = {'~mongodb_uri': '', 'mongodb_host': 'robot', 'mongodb_port': 4444}

    def get_param(name, default=None):
        asked.append(name)
        return params.get(name, default)
    uri = ros_client_uri(get_param, logerr=lambda *_: None, logwarn=lambda *_: None)
    assert uri == 'mongodb://robot:4444/?directConnection=true'
    assert {'mongodb_host', 'mongodb_port', 'mongodb_connection_string'} <= set(asked)
    params['~mongodb_uri'] = 'mongodb://10.0.0.7:5000/'
    assert ros_client_uri(get_param, logerr=lambda *_: None, logwarn=lambda *_: None) == 'mongodb://10.0.0.7:5000/'

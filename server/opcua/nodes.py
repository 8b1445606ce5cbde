"""Build the address space of server/opcua/model.py in an asyncua Server: Objects/PipeBolt with
one object per group, variables with descriptions (AnalogUnitType with EngineeringUnits where
the value has a unit), and the methods. NodeIds are strings in the pipebolt namespace, the
browse path: ns=<pipebolt>;s=PipeBolt.Status.State, ns=<pipebolt>;s=PipeBolt.Stop."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from asyncua import Node, Server, ua

from server.opcua.model import NAMESPACE_URI, OBJECTS, ROOT, VARIABLES, Variable

ANALOG_UNIT_TYPE = ua.NodeId(ua.ObjectIds.AnalogUnitType)
BASE_DATA_VARIABLE_TYPE = ua.NodeId(ua.ObjectIds.BaseDataVariableType)


@dataclass(frozen=True)
class Method:
    name: str
    description: str
    callback: Callable  # async (parent NodeId, *inputs) -> list[ua.Variant] | ua.CallMethodResult
    inputs: tuple[ua.Argument, ...] = ()
    outputs: tuple[ua.Argument, ...] = ()


def argument(name: str, vtype: ua.VariantType, description: str) -> ua.Argument:
    return ua.Argument(
        Name=name,
        DataType=ua.NodeId(vtype.value),
        ValueRank=ua.ValueRank.Scalar,
        ArrayDimensions=[],
        Description=ua.LocalizedText(description),
    )


def node_id(ns: int, path: str) -> ua.NodeId:
    return ua.NodeId(f"{ROOT}.{path.replace('/', '.')}", ns)


async def build(server: Server, methods: list[Method]) -> tuple[int, dict[str, ua.NodeId]]:
    """(namespace index, {variable path: NodeId}) after adding everything to `server`."""
    ns = await server.register_namespace(NAMESPACE_URI)
    root = await server.nodes.objects.add_object(ua.NodeId(ROOT, ns), ua.QualifiedName(ROOT, ns))
    await _describe(root, "the pipebolt bolt-fastening robot: its controller and current run")
    groups: dict[str, Node] = {}
    for name, text in OBJECTS.items():
        groups[name] = await root.add_object(node_id(ns, name), ua.QualifiedName(name, ns))
        await _describe(groups[name], text)
    ids: dict[str, ua.NodeId] = {}
    for v in VARIABLES:
        group, name = v.path.split("/")
        ids[v.path] = await _add_variable(groups[group], ns, v, name)
    for m in methods:
        node = await root.add_method(
            node_id(ns, m.name),
            ua.QualifiedName(m.name, ns),
            m.callback,
            list(m.inputs),
            list(m.outputs),
        )
        await _describe(node, m.description)
    return ns, ids


async def _describe(node: Node, text: str) -> None:
    await node.write_attribute(
        ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(text)))
    )


async def _add_variable(parent: Node, ns: int, v: Variable, name: str) -> ua.NodeId:
    attrs = ua.VariableAttributes()
    attrs.DisplayName = ua.LocalizedText(name)
    attrs.Description = ua.LocalizedText(v.description)
    attrs.DataType = ua.NodeId(v.vtype.value)
    attrs.Value = ua.Variant(v.initial, v.vtype)
    if v.is_array:
        attrs.ValueRank = ua.ValueRank.OneDimension
        attrs.ArrayDimensions = [0]  # the length may change (joints)
    else:
        attrs.ValueRank = ua.ValueRank.Scalar
    attrs.AccessLevel = attrs.UserAccessLevel = ua.AccessLevel.CurrentRead.mask
    attrs.WriteMask = attrs.UserWriteMask = 0
    item = ua.AddNodesItem(
        RequestedNewNodeId=node_id(ns, v.path),
        BrowseName=ua.QualifiedName(name, ns),
        NodeClass=ua.NodeClass.Variable,
        ParentNodeId=parent.nodeid,
        ReferenceTypeId=ua.NodeId(ua.ObjectIds.HasComponent),
        TypeDefinition=ANALOG_UNIT_TYPE if v.unit is not None else BASE_DATA_VARIABLE_TYPE,
        NodeAttributes=attrs,
    )
    (result,) = await parent.session.add_nodes([item])
    result.StatusCode.check()
    if v.unit is not None:
        node = parent.__class__(parent.session, result.AddedNodeId)
        await node.add_property(
            ua.NodeId(f"{node_id(ns, v.path).Identifier}.EngineeringUnits", ns),
            ua.QualifiedName("EngineeringUnits", 0),
            v.unit,
            ua.VariantType.ExtensionObject,
            ua.NodeId(ua.ObjectIds.EUInformation),
        )
    return result.AddedNodeId

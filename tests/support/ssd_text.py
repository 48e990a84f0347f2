"""SSD text for the SSP tests, written the way the tools write it: components of the fixture FMUs
(Integrator, Gain), inline parameter sets, connections, and a zipped .ssp of given entries."""

import stat
import zipfile

HEAD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
  xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
  xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations" version="1.0" name="{name}">
"""
TAIL = "</ssd:SystemStructureDescription>\n"


def integrator(name="integrator", extra="", x_unit="", bind="", source="Integrator.fmu"):
    unit = f' unit="{x_unit}"' if x_unit else ""
    return f"""<ssd:Component name="{name}" source="{source}">
  <ssd:Connectors>
    <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
    <ssd:Connector name="x" kind="output"><ssc:Real{unit}/></ssd:Connector>{extra}
  </ssd:Connectors>{bind}
</ssd:Component>"""


def gain(name="gain", u_unit="", bind=""):
    unit = f' unit="{u_unit}"' if u_unit else ""
    return f"""<ssd:Component name="{name}" source="Gain.fmu">
  <ssd:Connectors>
    <ssd:Connector name="u" kind="input"><ssc:Real{unit}/></ssd:Connector>
    <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
  </ssd:Connectors>{bind}
</ssd:Component>"""


def inline(params, mapping=""):
    body = "".join(f'<ssv:Parameter name="{n}"><ssv:Real value="{v}"/></ssv:Parameter>' for n, v in params.items())
    return f"""
<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
  <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>{body}</ssv:Parameters></ssv:ParameterSet>
</ssd:ParameterValues>{mapping}</ssd:ParameterBinding></ssd:ParameterBindings>"""


def ssd(
    elements,
    connections="",
    name="sys",
    units="",
    experiment='<ssd:DefaultExperiment startTime="0" stopTime="1"/>',
    system_extra="",
    system_tail="",
):
    return (
        HEAD.format(name=name)
        + f'<ssd:System name="{name}">{system_extra}<ssd:Elements>{elements}</ssd:Elements>'
        + (f"<ssd:Connections>{connections}</ssd:Connections>" if connections else "")
        + system_tail
        + "</ssd:System>"
        + units
        + experiment
        + TAIL
    )


def conn(a, b, inner=""):
    (ea, ca), (eb, cb) = a.split("."), b.split(".")
    return (
        f'<ssd:Connection startElement="{ea}" startConnector="{ca}" endElement="{eb}" '
        f'endConnector="{cb}">{inner}</ssd:Connection>'
    )


def _ssp(path, entries, links=()):
    with zipfile.ZipFile(path, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)
        for name, target in links:
            info = zipfile.ZipInfo(name)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            z.writestr(info, target)
    return path

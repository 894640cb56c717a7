// What the annotator sees of the labels: q1 and q2 as red spheres fixed in the room (with
// the axis between them), the part point as a green sphere at the interacting hand's
// thumb–index midpoint, and the grabbed point highlighted.
using UnityEngine;

namespace Vrgps.Unity
{
    public sealed class Markers : MonoBehaviour
    {
        public VrgpsRig rig;
        public float sphereM = 0.015f;
        public Color axisColour = new Color(0.9f, 0.15f, 0.1f);
        public Color partColour = new Color(0.1f, 0.85f, 0.25f);

        readonly GameObject[] axis = new GameObject[2];
        GameObject part;
        LineRenderer line;

        void Start()
        {
            for (int i = 0; i < 2; i++) axis[i] = Sphere("q" + (i + 1), axisColour);
            part = Sphere("p", partColour);
            line = gameObject.AddComponent<LineRenderer>();
            line.positionCount = 2;
            line.startWidth = line.endWidth = 0.004f;
            line.material = new Material(Shader.Find("Sprites/Default")) { color = axisColour };
        }

        GameObject Sphere(string name, Color colour)
        {
            var s = GameObject.CreatePrimitive(PrimitiveType.Sphere);
            s.name = name;
            Destroy(s.GetComponent<Collider>());
            s.transform.SetParent(transform, false);
            s.transform.localScale = Vector3.one * sphereM * 2;
            s.GetComponent<Renderer>().material.color = colour;
            s.SetActive(false);
            return s;
        }

        void LateUpdate()
        {
            if (rig == null) return;
            for (int i = 0; i < 2; i++)
            {
                var at = rig.Axis.PointAt(i);
                axis[i].SetActive(at.HasValue);
                if (at.HasValue) axis[i].transform.position = new Vector3(at.Value.X, at.Value.Y, at.Value.Z);
                axis[i].transform.localScale = Vector3.one * sphereM * (rig.Axis.Grabbed == i ? 3 : 2);
            }
            line.enabled = axis[0].activeSelf && axis[1].activeSelf;
            if (line.enabled)
            {
                line.SetPosition(0, axis[0].transform.position);
                line.SetPosition(1, axis[1].transform.position);
            }
            var p = rig.PartPoint;
            part.SetActive(p.HasValue);
            if (p.HasValue) part.transform.position = p.Value;
        }
    }
}

// The small panel the annotator reads: connection, recording state (red while recording,
// flashing on the start/stop gesture), object and part class, view, take count, head
// tracking, battery and the last rejection; and three buttons pressed with the interacting
// hand's index tip (next part class, next view, discard the last take). A TextMesh and
// cubes built at start, so the panel needs no canvas, font asset or UI input module.
using UnityEngine;
using Vrgps.Core;

namespace Vrgps.Unity
{
    public sealed class StatusPanel : MonoBehaviour
    {
        public VrgpsRig rig;
        [Tooltip("Where the panel sits relative to the head when it starts, metres.")]
        public Vector3 offsetFromHead = new Vector3(-0.25f, -0.1f, 0.6f);

        TextMesh text;
        Renderer background;
        readonly PokeButton[] pokes = { new PokeButton(), new PokeButton(), new PokeButton() };
        readonly Transform[] buttons = new Transform[3];
        static readonly string[] ButtonLabels = { "class", "view", "discard" };

        void Start()
        {
            if (rig != null && rig.head != null)
            {
                transform.position = rig.head.TransformPoint(offsetFromHead);
                transform.rotation = Quaternion.LookRotation(transform.position - rig.head.position);
            }
            var plate = GameObject.CreatePrimitive(PrimitiveType.Cube);
            plate.name = "background";
            Destroy(plate.GetComponent<Collider>());
            plate.transform.SetParent(transform, false);
            plate.transform.localPosition = new Vector3(0.1f, -0.06f, 0.005f);
            plate.transform.localScale = new Vector3(0.24f, 0.16f, 0.004f);
            background = plate.GetComponent<Renderer>();
            var label = new GameObject("text");
            label.transform.SetParent(transform, false);
            text = label.AddComponent<TextMesh>();
            text.font = Resources.GetBuiltinResource<Font>("LegacyRuntime.ttf");
            label.GetComponent<MeshRenderer>().material = text.font.material;
            text.fontSize = 48;
            text.characterSize = 0.0025f;
            text.anchor = TextAnchor.UpperLeft;
            text.color = Color.white;
            for (int i = 0; i < buttons.Length; i++)
            {
                var b = GameObject.CreatePrimitive(PrimitiveType.Cube);
                b.name = "button " + ButtonLabels[i];
                Destroy(b.GetComponent<Collider>());
                b.transform.SetParent(transform, false);
                b.transform.localPosition = new Vector3(0.02f + 0.08f * i, -0.17f, 0f);
                b.transform.localScale = new Vector3(0.06f, 0.03f, 0.01f);
                buttons[i] = b.transform;
                var caption = new GameObject("label");
                caption.transform.SetParent(b.transform, false);
                caption.transform.localPosition = new Vector3(0f, 0f, -0.6f);
                var t = caption.AddComponent<TextMesh>();
                t.font = text.font;
                caption.GetComponent<MeshRenderer>().material = text.font.material;
                t.text = ButtonLabels[i];
                t.fontSize = 48;
                t.characterSize = 0.04f;
                t.anchor = TextAnchor.MiddleCenter;
                t.color = Color.black;
            }
        }

        void Update()
        {
            if (rig == null || rig.Client == null || text == null) return;
            var c = rig.Client;
            var state = c.LastRecordingState == null ? "unknown" : c.LastRecordingState.State.ToString().ToLowerInvariant();
            float battery = SystemInfo.batteryLevel;
            text.text = string.Format(
                "server: {0}\nrecording: {1}{2}\nobject: {3} ({4}), view {5}\ntakes: {6}\nhead: {7}, recentres {8}\nbattery: {9}\n{10}",
                c.State.ToString().ToLowerInvariant(),
                state,
                c.Recording ? "  ●" : "",
                rig.objectId,
                rig.partClass,
                rig.view,
                rig.TakeCount,
                rig.HeadState.ToString().ToLowerInvariant(),
                rig.Recentres,
                battery < 0 ? "?" : Mathf.RoundToInt(battery * 100) + " %",
                c.LastReject == null ? "" : "refused: " + c.LastReject.Reason);
            if (background != null)
            {
                bool flash = Time.time - rig.LastCueTime < 0.3f;
                background.material.color = flash ? Color.white
                    : c.Recording ? new Color(0.6f, 0.05f, 0.05f, 0.85f)
                    : c.State == ConnectionState.Connected ? new Color(0.05f, 0.05f, 0.05f, 0.8f)
                    : new Color(0.5f, 0.35f, 0.0f, 0.85f);
            }
            var tip = rig.InteractingIndexTip;
            var at = tip.HasValue ? new Vec3(tip.Value.x, tip.Value.y, tip.Value.z) : new Vec3(0, 0, 0);
            for (int i = 0; i < buttons.Length; i++)
            {
                if (buttons[i] == null) continue;
                var centre = buttons[i].position;
                if (!pokes[i].Update(tip.HasValue, at, new Vec3(centre.x, centre.y, centre.z))) continue;
                if (i == 0) NextPartClass();
                else if (i == 1) NextView();
                else DiscardLastTake();
            }
        }

        /// <summary>The next part class, for the first button.</summary>
        public void NextPartClass()
        {
            var next = (PartClass)(((int)rig.partClass + 1) % 6);
            rig.Choose(rig.objectId, next, rig.view);
        }

        /// <summary>The next view, for the second button.</summary>
        public void NextView() { rig.Choose(rig.objectId, rig.partClass, (ushort)(rig.view + 1)); }

        /// <summary>Discards the last take, for the third button.</summary>
        public void DiscardLastTake() { rig.Client.DiscardLastTake(); }
    }
}

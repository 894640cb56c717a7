// The small panel the annotator reads: connection, recording state (red while recording,
// flashing on the start/stop gesture), object and part class, view, take count, battery and
// the last rejection. A world-space Text kept in front of the annotator.
using UnityEngine;
using UnityEngine.UI;
using Vrgps.Core;

namespace Vrgps.Unity
{
    public sealed class StatusPanel : MonoBehaviour
    {
        public VrgpsRig rig;
        public Text text;
        public Image background;

        void Update()
        {
            if (rig == null || rig.Client == null || text == null) return;
            var c = rig.Client;
            var state = c.LastRecordingState == null ? "unknown" : c.LastRecordingState.State.ToString().ToLowerInvariant();
            float battery = SystemInfo.batteryLevel;
            text.text = string.Format(
                "server: {0}\nrecording: {1}{2}\nobject: {3} ({4}), view {5}\ntakes: {6}\nbattery: {7}\n{8}",
                c.State.ToString().ToLowerInvariant(),
                state,
                c.Recording ? "  ●" : "",
                rig.objectId,
                rig.partClass,
                rig.view,
                rig.TakeCount,
                battery < 0 ? "?" : Mathf.RoundToInt(battery * 100) + " %",
                c.LastReject == null ? "" : "refused: " + c.LastReject.Reason);
            if (background != null)
            {
                bool flash = Time.time - rig.LastCueTime < 0.3f;
                background.color = flash ? Color.white
                    : c.Recording ? new Color(0.6f, 0.05f, 0.05f, 0.85f)
                    : c.State == ConnectionState.Connected ? new Color(0.05f, 0.05f, 0.05f, 0.8f)
                    : new Color(0.5f, 0.35f, 0.0f, 0.85f);
            }
        }

        /// <summary>For the panel's buttons.</summary>
        public void NextPartClass()
        {
            var next = (PartClass)(((int)rig.partClass + 1) % 6);
            rig.Choose(rig.objectId, next, rig.view);
        }

        public void NextView() { rig.Choose(rig.objectId, rig.partClass, (ushort)(rig.view + 1)); }

        public void DiscardLastTake() { rig.Client.DiscardLastTake(); }
    }
}

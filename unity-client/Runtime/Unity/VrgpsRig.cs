// The annotator's rig on the headset: owns the connection to the server, and each frame
// sends the head pose and both hands (stamped with one monotonic clock, the one clock sync
// uses), lets the interacting hand place the axis before a take, and turns a pinch of the
// other hand into the start/stop gesture with a visible and audible cue. Thin: the logic
// is in Vrgps.Core (tested under Mono); this only reads Unity and XR Hands.
using System;
using System.Collections.Generic;
using UnityEngine;
using UnityEngine.XR;
using UnityEngine.XR.Hands;
using Vrgps.Core;

namespace Vrgps.Unity
{
    public sealed class VrgpsRig : MonoBehaviour
    {
        [Header("Server")]
        [Tooltip("ws://LAPTOP:8080/v1/rigs/RIG/headset")]
        public string serverUrl = "ws://192.168.1.10:8080/v1/rigs/rig-1/headset";
        public string rigToken = "rig-1-dev-token";

        [Header("Take")]
        public string objectId = "box-001";
        public PartClass partClass = PartClass.Lid;
        public ushort view = 0;
        [Tooltip("The hand that touches the object; the other hand's pinch starts and stops takes.")]
        public Handedness interactingHand = Handedness.Right;

        [Header("Scene")]
        [Tooltip("The XR Origin's camera (the head).")]
        public Transform head;
        [Tooltip("The XR Origin's tracking space (its Camera Offset), which XR Hands poses are relative to; none: the world.")]
        public Transform trackingSpace;
        [Tooltip("Played on start (and, pitched down, on stop).")]
        public AudioSource cue;

        public HeadsetClient Client { get; private set; }
        /// <summary>Takes the server has recorded this session.</summary>
        public uint TakeCount { get { var s = Client == null ? null : Client.LastRecordingState; return s == null ? 0 : s.TakeCount; } }
        /// <summary>The axis being placed (q1, q2), in the Unity world.</summary>
        public readonly AxisEditor Axis = new AxisEditor();
        /// <summary>The interacting hand's thumb–index midpoint, when tracked.</summary>
        public Vector3? PartPoint { get; private set; }
        /// <summary>When the last start/stop gesture was seen (for the panel's flash).</summary>
        public float LastCueTime { get; private set; }

        readonly PinchGesture recordGesture = new PinchGesture();
        readonly PinchGesture placeGesture = new PinchGesture();
        XRHandSubsystem hands;
        uint recentres;
        float nextStatus;

        void Start()
        {
            var hello = new Hello
            {
                DeviceId = SystemInfo.deviceUniqueIdentifier,
                AppVersion = Application.version,
                TrackingOrigin = TrackingOrigin.Stage,
                InteractingHand = interactingHand,
            };
            Client = new HeadsetClient(new Uri(serverUrl), rigToken, hello, new MonotonicClock());
            Client.Log += line => Debug.Log("[vrgps] " + line);
            Client.Start();
            Client.SelectObject(objectId, partClass);
            Client.SetView(view);
            UseStageOrigin();
        }

        /// <summary>The stage origin (OpenXR STAGE through Unity's Floor mode): the room does
        /// not move when the headset is taken off and put on again.</summary>
        void UseStageOrigin()
        {
            var inputs = new List<XRInputSubsystem>();
            SubsystemManager.GetSubsystems(inputs);
            foreach (var input in inputs)
            {
                input.TrySetTrackingOriginMode(TrackingOriginModeFlags.Floor);
                input.trackingOriginUpdated += _ => recentres++;
            }
        }

        void OnDestroy()
        {
            if (Client != null) Client.Stop();
        }

        /// <summary>Choose another object, part class or view (from the panel's buttons).</summary>
        public void Choose(string newObjectId, PartClass newClass, ushort newView)
        {
            objectId = newObjectId;
            partClass = newClass;
            view = newView;
            Client.SelectObject(objectId, partClass);
            Client.SetView(view);
        }

        void Update()
        {
            long now = Client.NowNs();
            if (head != null)
                Client.SendPose(ToVec(head.position), ToQuat(head.rotation), TrackingState.Tracked, now);
            if (hands == null || !hands.running)
            {
                var list = new List<XRHandSubsystem>();
                SubsystemManager.GetSubsystems(list);
                hands = list.Count > 0 ? list[0] : null;
            }
            if (hands != null)
            {
                var left = ToHand(hands.leftHand, trackingSpace);
                var right = ToHand(hands.rightHand, trackingSpace);
                Client.SendHands(left, right, now);
                var interacting = interactingHand == Handedness.Right ? right : left;
                var other = interactingHand == Handedness.Right ? left : right;
                HandleRecordGesture(other, now);
                HandleAxis(interacting, now);
            }
            if (Time.time >= nextStatus)
            {
                nextStatus = Time.time + 2f;
                Client.SendStatus(SystemInfo.batteryLevel, SystemInfo.batteryStatus == BatteryStatus.Charging, head == null, recentres);
            }
        }

        void HandleRecordGesture(Vrgps.Core.Hand other, long now)
        {
            if (!recordGesture.Update(other, now)) return;
            // The server's detector sees the same pinch in the hands stream; this is the
            // headset's belief (in every pose) and the annotator's cue.
            Client.Recording = !Client.Recording;
            LastCueTime = Time.time;
            if (cue != null)
            {
                cue.pitch = Client.Recording ? 1.2f : 0.8f;
                cue.Play();
            }
        }

        void HandleAxis(Vrgps.Core.Hand interacting, long now)
        {
            PartPoint = null;
            if (!interacting.Tracked) return;
            var a = interacting.Joints[Vrgps.Core.Hand.ThumbTip].Position;
            var b = interacting.Joints[Vrgps.Core.Hand.IndexTip].Position;
            var mid = new Vec3((a.X + b.X) / 2, (a.Y + b.Y) / 2, (a.Z + b.Z) / 2);
            PartPoint = new Vector3(mid.X, mid.Y, mid.Z);
            // The axis is placed before a take, not while the part is being moved.
            if (Client.Recording) return;
            placeGesture.Update(interacting, now);
            var edit = Axis.Update(placeGesture.Closed, mid, now);
            if (edit != null) Client.PlacePoint(edit.Point, edit.Action, edit.Position);
        }

        static Vrgps.Core.Hand ToHand(XRHand hand, Transform space)
        {
            var h = new Vrgps.Core.Hand { Tracked = hand.isTracked, Confidence = hand.isTracked ? 1f : 0f };
            for (int i = 0; i < Vrgps.Core.Hand.JointCount; i++)
            {
                var joint = hand.GetJoint((XRHandJointID)JointOrder.UnityIdOf(i));
                var j = new Joint { Rotation = Quat.Identity };
                Pose pose;
                if (joint.TryGetPose(out pose))
                {
                    // Into the world, where the head and the axis points are.
                    if (space != null) pose = new Pose(space.TransformPoint(pose.position), space.rotation * pose.rotation);
                    j.Position = ToVec(pose.position);
                    j.Rotation = ToQuat(pose.rotation);
                    j.Flags = JointFlags.All;
                }
                float radius;
                if (joint.TryGetRadius(out radius)) j.RadiusM = Mathf.Clamp01(radius);
                h.Joints[i] = j;
            }
            // XR Hands gives no pinch strength: from the thumb–index gap (1 at 0 cm, 0 at 5 cm).
            var t = h.Joints[Vrgps.Core.Hand.ThumbTip].Position;
            var x = h.Joints[Vrgps.Core.Hand.IndexTip].Position;
            float gap = Vector3.Distance(new Vector3(t.X, t.Y, t.Z), new Vector3(x.X, x.Y, x.Z));
            h.PinchStrength = hand.isTracked ? Mathf.Clamp01(1f - gap / 0.05f) : 0f;
            return h;
        }

        static Vec3 ToVec(Vector3 v) { return new Vec3(v.x, v.y, v.z); }

        static Quat ToQuat(Quaternion q) { return new Quat(q.x, q.y, q.z, q.w).Normalised(); }
    }
}
